"""The inference spread of the decoded sigma points on the known-truth benchmark, chosen on a validation simulation.

    python -m benchmarks.known_truth_spread --root R --validate-on R13 [--rows cuae_k65 ...] [--spreads 6 7 8 ...]

Every sigma row of a stored known-truth run (its bundle under `--root`/runs, trained by benchmarks.known_truth) is
decoded at each spread of the grid (`inference.sigma_spread`, in stds of the prior; the training spread
sqrt(D + lambda) is always in) on the forked recordings of `--validate-on` (a known-truth root simulated with another
`--seed`, e.g. `python -m benchmarks.known_truth --data-only --root R13 --seed 13 --minutes 2 --recording-s 30`).
The rule, fixed before any test figure is read: the spread of the highest validation route recall, the training
spread unless one is strictly higher. Then the run's own test samples (`--root`'s forked recordings) are scored at
the training and the chosen spread, with paired-bootstrap 95 % intervals of the differences
(benchmarks.known_truth.paired_differences). Nothing is retrained.

Writes benchmarks/results/NAME.json (`rows.<row>.{training_spread, validation.<spread>, chosen_spread, test}`) and
NAME.md; `cuae calibrate --sigma-spread S` sets a chosen spread on a bundle.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.collected import check_grid
from benchmarks.common import publish
from benchmarks.known_truth import paired_differences, simulated_seed
from benchmarks.sigma_spread import at_spread, load, training_spread
from model.trajectory.config import check_spread

PROG = "python -m benchmarks.known_truth_spread"
SIGMA_ROWS = ("cuae_k65", "cuae_k6", "cuae_clusters", "gmm_cuae")  # the known-truth rows that decode sigma points
FIGURES = ("route_recall", "weight_tv", "true_nll", "minADE", "minFDE", "rollout_recall")
QUICK_SAMPLES = 60
GRID = (6.0, 6.5, 7.0, 8.0, 9.0, 10.0, 12.0, 14.0, 16.0)  # stds: the grid every committed run used


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="the known-truth run's root (its runs/<row>/bundle and cache)")
    p.add_argument("--validate-on", required=True, metavar="ROOT",
                   help="a known-truth root simulated with another --seed: the spreads are chosen on it")
    p.add_argument("--rows", nargs="+", default=["cuae_k65"], choices=SIGMA_ROWS)
    p.add_argument("--spreads", type=float, nargs="+", default=list(GRID),
                   help="stds (the training spread is always in; default: session 28's grid)")
    p.add_argument("--samples", type=int, default=0, help="first N forked samples of each root (0: all)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--quick", action="store_true", help=f"{QUICK_SAMPLES} samples of each root, spread 7 only")
    p.add_argument("--name", default="known_truth_spread")
    args = p.parse_args(argv)
    check_grid(p, "--spreads", args.spreads, check_spread, "stds")
    if args.samples < 0:
        p.error(f"--samples: {args.samples} must be >= 0")
    if args.quick:
        args.samples, args.spreads, args.name = QUICK_SAMPLES, [7.0], args.name + "_quick"
    return args


def forked(root: Path, sample: Any, n: int, flag: str) -> tuple[Any, np.ndarray]:
    """The forked test samples of a known-truth root (the first n, 0: all); exit 2 naming the flag without a cache."""
    from model.data.cache import open_split

    cache = root / "cache"
    if not (cache / "manifest.json").is_file():
        print(f"{PROG}: {flag} {root}: no known-truth cache at {cache} (make one with python -m "
              "benchmarks.known_truth --data-only)", file=sys.stderr, flush=True)
        raise SystemExit(2)
    ds = open_split(cache, "val", sample=sample)
    idx = ds.alternatives_indices()
    return ds, idx[:n] if n else idx


def scored(predictor: Any, ds: Any, idx: np.ndarray, spread: float) -> dict[str, Any]:
    """The known-truth figures of the predictor decoded at `spread` (0: the training spread), per sample kept."""
    from model.trajectory.known_truth import evaluate_known_truth

    at_spread(predictor, spread)
    try:
        return evaluate_known_truth(lambda batch, _alt: predictor.predict(batch), ds, idx)
    finally:
        at_spread(predictor, 0.0)


def summary(res: dict[str, Any]) -> dict[str, Any]:
    out = {k: res[k] for k in FIGURES if k in res}
    return out | {"multimodal_recall": res["multimodal"]["route_recall"], "misses": res.get("misses"),
                  "recall_by_route_prob": res.get("recall_by_route_prob"),
                  "per_scenario_recall": {s: v["route_recall"] for s, v in res["per_scenario"].items()}}


def chosen_spread(validation: dict[str, dict[str, Any]]) -> float:
    """The rule: the spread of highest validation route recall; the training spread (0) unless one is strictly
    higher, and of equal higher ones the smallest."""
    return float(min(validation, key=lambda s: (-validation[s]["route_recall"], s != "0.0", float(s))))


def analyse(predictor: Any, val: tuple[Any, np.ndarray], test: tuple[Any, np.ndarray],
            spreads: list[float]) -> dict[str, Any]:
    """Every spread's validation figures, the chosen spread, and the test figures of it and of the training one."""
    training = training_spread(predictor)
    validation: dict[str, dict[str, Any]] = {}
    for s in sorted({0.0, *spreads}):
        t0 = time.perf_counter()
        validation[str(s)] = summary(scored(predictor, *val, s))
        print(f"  validation, spread {s or training:.2f}: recall {validation[str(s)]['route_recall']:.3f} "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    chosen = chosen_spread(validation)
    paper = scored(predictor, *test, 0.0)
    out: dict[str, Any] = {"training_spread": training, "validation": validation, "chosen_spread": chosen,
                           "test": {"samples": paper["count"], "training": summary(paper)}}
    if chosen != 0.0:
        best = scored(predictor, *test, chosen)
        out["test"] |= {"chosen": summary(best), "chosen_minus_training": paired_differences(best, paper)}
    return out


def fmt(v: Any, nd: int = 3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def figure_line(name: str, v: dict[str, Any]) -> str:
    m = (v.get("misses") or {}).get("count", {})
    causes = " / ".join(str(m.get(k, "-")) for k in ("off_route", "behind", "ahead", "lateral"))
    return (f"| {name} | {fmt(v['route_recall'])} | {fmt(v['multimodal_recall'])} | {fmt(v['weight_tv'])} | "
            f"{fmt(v['true_nll'], 2)} | {fmt(v.get('rollout_recall'))} | {fmt(v['minFDE'])} | {causes} |")


def split_line(a: dict[str, Any], b: dict[str, Any]) -> str:
    """Per scenario and per band of the true route's probability, spread a's recall -> spread b's."""
    scenarios = a.get("per_scenario_recall") or {}
    parts = [f"{name.removeprefix('Sim_')} {fmt(v)} -> {fmt(b['per_scenario_recall'][name])}"
             for name, v in scenarios.items()]
    bands = a.get("recall_by_route_prob") or {}
    parts += [f"{band} ({v['routes']} routes) {fmt(v['route_recall'])} -> "
              f"{fmt(b['recall_by_route_prob'][band]['route_recall'])}" for band, v in bands.items()]
    return "; ".join(parts)


HEADER = ["| spread (std) | route recall | multimodal recall | weight TV | true NLL 3 s | rollout recall | minFDE | "
          "missed: no mode / behind / ahead / beside |", "|---|---|---|---|---|---|---|---|"]


def markdown(result: dict[str, Any]) -> str:
    lines = ["# The inference spread of the sigma points on the known truth", "", f"`{result['command']}`", "",
             "Per row: validation figures per spread (0 = the training spread), the chosen spread (highest validation "
             "route recall, fixed before any test figure was read, **bold**), and on the run's test samples the "
             "training and the chosen spread with paired-bootstrap 95 % intervals of the differences (chosen - "
             "training).", ""]
    for row, r in result["rows"].items():
        lines += [f"## {row}", "", f"`{r['bundle']}`; training spread {r['training_spread']:.3f} std; validation "
                  f"`{result['validate_on']}`", "", *HEADER]
        for s, v in r["validation"].items():
            name = f"{float(s) or r['training_spread']:.2f}" + (" (training)" if float(s) == 0.0 else "")
            lines.append(figure_line(f"**{name}**" if float(s) == r["chosen_spread"] else name, v))
        t = r["test"]
        lines += ["", f"Test ({t['samples']} forked samples of `{result['root']}`):", "", *HEADER,
                  figure_line("training", t["training"])]
        if "chosen" in t:
            lines.append(figure_line(f"chosen {r['chosen_spread']:.2f}", t["chosen"]))
            lines += ["", "Route recall, training -> chosen: " + split_line(t["training"], t["chosen"])]
            for metric, d in (t["chosen_minus_training"] or {}).items():
                verdict = {True: "better", False: "worse", None: "not resolved"}[d["better"]]
                lines.append(f"\n{metric} chosen - training: {d['diff']:+.4f} [{d['ci95'][0]:+.4f}, "
                             f"{d['ci95'][1]:+.4f}] ({verdict})")
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    root, val_root = Path(args.root), Path(args.validate_on)
    seed = simulated_seed(val_root)
    if seed is not None and seed == simulated_seed(root):
        print(f"{PROG}: --validate-on {val_root}: simulated with the run's own seed {seed}: its recordings would be "
              "the test data, not a validation set", file=sys.stderr, flush=True)
        raise SystemExit(2)
    out: dict[str, Any] = {}
    for row in args.rows:
        bundle = root / "runs" / row / "bundle"
        if not bundle.is_dir():
            print(f"{PROG}: --rows {row}: no trained bundle at {bundle}", file=sys.stderr, flush=True)
            raise SystemExit(2)
        predictor = load(bundle, PROG, f"--rows {row}:")
        sample = predictor.sample_config
        val = forked(val_root, sample, args.samples, "--validate-on")
        test = forked(root, sample, args.samples, "--root")
        print(f"{row}: {bundle}", file=sys.stderr, flush=True)
        out[row] = {"bundle": str(bundle), **analyse(predictor, val, test, args.spreads)}
    publish(args.name, "known_truth_spread", argv, {"root": str(root), "validate_on": str(val_root), "rows": out},
            markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
