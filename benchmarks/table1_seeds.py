"""Table I rows over training seeds that were trained and scored in separate runs directories.

    python -m benchmarks.table1_seeds --tables table1_gmm table1_gmm_s1 [table1_gmm_s2 ...] --name table1_gmm_seeds

Each TABLE is a committed benchmarks/results/TABLE.json of benchmarks.table1_report, one training seed each (its
`table_seed`; 0 when absent). They must share the recipe: the same rows, rounds, round samples, schedule and
held-out samples; otherwise this refuses (exit 2). Per row: minADE / minFDE per seed, their mean and standard
deviation over seeds. Per finding of those tables: the paired difference of each seed with its bootstrap interval
(the held-out samples' noise at one set of weights), and over seeds the mean, the standard deviation and a
t-interval (n - 1 degrees of freedom: the training-seed noise, which the per-seed intervals do not contain).

Verdict over seeds: "holds in every seed" or "the opposite holds in every seed" when every seed's interval says
so; otherwise "not resolved across seeds". Writes benchmarks/results/NAME.json and NAME.md; no training, no
scoring (a second).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from benchmarks.common import RESULTS_DIR, write_atomic, write_result
from benchmarks.verdicts import fmt, over_seeds, verdict

RECIPE_KEYS = ("epochs", "round_samples", "schedule", "count", "train_samples_seen")
METRICS = ("minADE", "minFDE")


def load_tables(names: list[str], results_dir: Path = RESULTS_DIR) -> dict[int, dict[str, Any]]:
    """{seed: table} from results_dir/NAME.json; ValueError naming the file on a repeated seed or a missing file."""
    tables: dict[int, dict[str, Any]] = {}
    for name in names:
        path = results_dir / f"{name}.json"
        if not path.is_file():
            raise ValueError(f"{path}: no such table (run benchmarks.table1_report --name {name} first)")
        table = json.loads(path.read_text())
        seed = int(table.get("table_seed") or 0)
        if seed in tables:
            raise ValueError(f"{path}: seed {seed} is already given by {tables[seed]['_name']}")
        tables[seed] = {**table, "_name": name}
    return dict(sorted(tables.items()))


def check_recipe(tables: dict[int, dict[str, Any]]) -> list[str]:
    """The rows every table has; ValueError naming the table, row and key where a recipe differs."""
    first_seed, first = next(iter(tables.items()))
    rows = sorted(first["rows"])
    for table in tables.values():
        if sorted(table["rows"]) != rows:
            raise ValueError(f"{table['_name']}: rows {sorted(table['rows'])}, but {first['_name']} has {rows}")
        if table["budget"]["schedule"] != first["budget"]["schedule"]:
            raise ValueError(f"{table['_name']}: schedule {table['budget']['schedule']!r}, but {first['_name']} has "
                             f"{first['budget']['schedule']!r}")
        for row in rows:
            for key in RECIPE_KEYS:
                a, b = table["rows"][row].get(key), first["rows"][row].get(key)
                if a != b:
                    raise ValueError(f"{table['_name']}: rows.{row}.{key} is {a!r}, but {first['_name']} "
                                     f"(seed {first_seed}) has {b!r}")
    return rows


def spread(values: list[float]) -> dict[str, Any]:
    """Mean, sample standard deviation and the t-interval of the mean over seeds (None below two seeds)."""
    n, mean = len(values), float(np.mean(values))
    if n < 2:
        return {"n": n, "mean": mean, "sd": None, "ci95": None}
    sd = float(np.std(values, ddof=1))
    half = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "sd": sd, "ci95": [mean - half, mean + half]}


def combine(tables: dict[int, dict[str, Any]]) -> dict[str, Any]:
    rows = check_recipe(tables)
    seeds = list(tables)
    out: dict[str, Any] = {"seeds": seeds, "tables": {str(s): t["_name"] for s, t in tables.items()}, "rows": {},
                           "findings": [], "eval_samples": next(iter(tables.values()))["eval_samples"]}
    for row in rows:
        entry: dict[str, Any] = {"label": tables[seeds[0]]["rows"][row]["label"]}
        for m in METRICS:
            values = [float(tables[s]["rows"][row]["metrics"][m]) for s in seeds]
            entry[m] = {"per_seed": values, **spread(values)}
        out["rows"][row] = entry
    for finding in tables[seeds[0]]["findings"]:
        same = [next((f for f in tables[s]["findings"] if f["claim"] == finding["claim"]), None) for s in seeds]
        if any(f is None for f in same):
            continue
        item: dict[str, Any] = {"claim": finding["claim"], "a": finding["a"], "b": finding["b"]}
        for m in METRICS:
            per_seed = [{"seed": s, "diff": f[m]["diff"], "ci95": f[m]["ci95"], "verdict": verdict(f[m]["ci95"])}
                        for s, f in zip(seeds, same, strict=True)]
            item[m] = {"per_seed": per_seed, **spread([p["diff"] for p in per_seed]),
                       "verdict": over_seeds([p["verdict"] for p in per_seed])}
        out["findings"].append(item)
    return out


def _mean_sd(s: dict[str, Any], sign: bool = False) -> str:
    return fmt(s["mean"], sign=sign) + ("" if s["sd"] is None else f" +- {s['sd']:.3f}")


def markdown(result: dict[str, Any], name: str) -> str:
    seeds = result["seeds"]
    lines = [f"# {name}: Table I rows over training seeds {', '.join(map(str, seeds))}", "",
             f"Tables (one seed each, the same recipe): {', '.join(result['tables'].values())}; every figure on all "
             f"{result['eval_samples']:,} held-out samples.", "",
             "| Model | " + " | ".join(f"seed {s} minADE / minFDE" for s in seeds) + " | mean +- sd minADE | "
             "mean +- sd minFDE |", "|---|" + "---|" * (len(seeds) + 2)]
    for row in result["rows"].values():
        cells = [f"{a:.3f} / {b:.3f}" for a, b in zip(row["minADE"]["per_seed"], row["minFDE"]["per_seed"],
                                                      strict=True)]
        lines.append(f"| {row['label']} | " + " | ".join(cells) + f" | {_mean_sd(row['minADE'])} | "
                     f"{_mean_sd(row['minFDE'])} |")
    lines += ["", "## The paper's findings over seeds (A - B; per seed: paired bootstrap 95 % interval over the "
              "held-out samples)", "",
              "| claim (A better than B) | metric | " + " | ".join(f"seed {s}" for s in seeds)
              + " | mean over seeds [t 95 % CI] | verdict over seeds |", "|---|---|" + "---|" * (len(seeds) + 2)]
    for f in result["findings"]:
        for m in METRICS:
            d = f[m]
            cells = [f"{fmt(p['diff'], sign=True)} [{fmt(p['ci95'][0], sign=True)}, {fmt(p['ci95'][1], sign=True)}]"
                     for p in d["per_seed"]]
            ci = "" if d["ci95"] is None else f" [{fmt(d['ci95'][0], sign=True)}, {fmt(d['ci95'][1], sign=True)}]"
            lines.append(f"| {f['claim']} | {m} | " + " | ".join(cells) + f" | {fmt(d['mean'], sign=True)}{ci} | "
                         f"{d['verdict']} |")
    lines += ["", "Per-seed intervals hold the sampling noise of the held-out samples at one set of weights; the "
              "interval over seeds (Student t, n - 1 degrees of freedom) holds the training-seed noise. A finding "
              "holds here only when every seed's interval says so."]
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tables", nargs="+", default=["table1_gmm", "table1_gmm_s1"],
                   help="benchmarks/results/TABLE.json of table1_report, one training seed each")
    p.add_argument("--name", default="table1_gmm_seeds")
    p.add_argument("--quick", action="store_true", help="the same (it reads committed tables only)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        result = combine(load_tables(args.tables, RESULTS_DIR))
    except (ValueError, KeyError) as exc:
        print(f"table1_seeds: {exc}", file=sys.stderr, flush=True)
        return 2
    write_atomic(RESULTS_DIR / f"{args.name}.md", markdown(result, args.name))
    write_result(args.name, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
