"""Table I of the paper on the real INTERACTION recordings: train, fit, evaluate every row under one budget.

    python -m benchmarks.table1 [--cache /work/cache/interaction_s10] [--quick | --full]

On this CPU (no --full) it runs benchmarks.table1_compact: the `_compact` backbone of every row trained to its
round budget, scored on every held-out sample with paired-bootstrap intervals (results/table1.json and .md). The
rest of this module is the paper-backbone driver of `--full` (the paper's schedule, for a GPU).

Every row (benchmarks.paper_figures.PAPER_TABLE1) is trained on the same fixed seeded subset of the cache's train
split (split by recording file, see the cache manifest) with the same epochs, batch size and learning rate; CXP rows
then get their mixture fitted on a seeded subset of the train split (--cxp-samples); every row and a
constant-velocity baseline are evaluated on the same fixed seeded subset of the validation recordings.
The default budget (2000 samples x 2 epochs at the paper's lr 1e-4, 1000 validation samples; about 31 min wall as
two processes, the second with --reverse) is sized for this shared 2-core CPU (a higher lr makes the cluster rows
fan out, see results/table1.md). `--full` is the paper's setting (whole train split, the configs' schedules: 30/40
epochs, lr 1e-4 halved at 10/15/20/25, whole val split) for a GPU.

Resumable: results are appended row by row to benchmarks/results/table1.json (a row already there with the same
budget is skipped; an interrupted row resumes from its last epoch checkpoint under --runs). Writes
benchmarks/results/table1.md with the paper's figures beside ours. Runs (weights trained on real data) live under
--runs, outside the repository, and are never committed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks.common import RESULTS_DIR, claim, environment, locked, resume_results, write_atomic, write_result

DEFAULT_CACHE = "/work/cache/interaction_s10"
DEFAULT_RUNS = "/work/runs/table1b"
METRICS = ("minADE", "minFDE", "miss", "nll_mix_1s", "nll_mix_2s", "nll_mix_3s", "nll_win_1s", "nll_win_2s",
           "nll_win_3s", "winner_prob", "top1_is_winner", "brier", "ece")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--runs", default=DEFAULT_RUNS, help="run directories (outside the repo)")
    p.add_argument("--train-samples", type=int, default=2000)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-4, help="initial learning rate of the short budget (the paper's)")
    p.add_argument("--milestones", type=int, nargs="*", default=[],
                   help="1-based epochs at which the short budget's lr is halved (default: none, constant lr)")
    p.add_argument("--eval-samples", type=int, default=1000)
    p.add_argument("--cxp-iter", type=int, default=30, help="EM iterations at most for the CXP mixtures")
    p.add_argument("--cxp-samples", type=int, default=1000,
                   help="training samples whose latent pairs fit the CXP mixture (0: the training subset)")
    p.add_argument("--reverse", action="store_true",
                   help="take rows in reverse order (a second process starts with the slow GMM rows)")
    p.add_argument("--rows", nargs="*", help="only these variants (default: all rows)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quick", action="store_true", help="smoke budget (<1 min on 3 rows), writes table1_quick.*")
    p.add_argument("--full", action="store_true", help="the paper's full-scale settings (for a GPU)")
    p.add_argument("--device", default="auto")
    p.add_argument("--fresh", action="store_true", help="discard stored rows of another budget")
    p.add_argument("--report-only", action="store_true", help="only rewrite the markdown from the stored JSON")
    p.add_argument("--note", action="append", default=[], help="with --report-only: add a note to JSON and markdown")
    return p.parse_args(argv)


def budget_of(args: argparse.Namespace) -> dict[str, Any]:
    if args.full:
        return {"mode": "full", "train_samples": "all", "epochs": "config (30; 40 for GMM)", "batch_size": 64,
                "lr": "1e-4 halved at epochs 10/15/20/25 (GMM 20/25/30/35)", "eval_samples": "all",
                "cxp_em_iter": 100, "seed": args.seed}
    if args.quick:
        args.train_samples, args.epochs, args.eval_samples, args.cxp_iter, args.cxp_samples = 48, 1, 48, 5, 48
        args.rows = args.rows or ["cvae_k6", "cuae_k6", "cxp_cuae_clusters"]
    schedule = f"halved at epochs {'/'.join(map(str, args.milestones))}" if args.milestones else "constant"
    return {"mode": "quick" if args.quick else "cpu", "train_samples": args.train_samples, "epochs": args.epochs,
            "batch_size": args.batch_size, "lr": args.lr, "lr_schedule": schedule, "eval_samples": args.eval_samples,
            "cxp_em_iter": args.cxp_iter, "cxp_fit_samples": cxp_fit_samples(args), "seed": args.seed}


def cxp_fit_samples(args: argparse.Namespace) -> int:
    """Training samples used for the CXP fit (a seeded subset of the train split; the training subset by default)."""
    return args.cxp_samples or args.train_samples


def row_config(name: str, args: argparse.Namespace):
    from model.trajectory.config import get_variant

    cfg = get_variant(name)
    if args.full:
        return cfg
    train = dataclasses.replace(cfg.train, epochs=args.epochs, max_samples=args.train_samples,
                                batch_size=args.batch_size, lr=args.lr,
                                milestones=tuple(args.milestones), gamma=0.5)
    return cfg.replace(train=train)


def run_row(name: str, label: str, paper: dict, args, train_ds, val_ds) -> dict[str, Any]:
    from model.trajectory.bundle import load_bundle
    from model.trajectory.evaluate import evaluate_predictor
    from model.trajectory.fit_mixture import fit_bundle_mixture
    from model.trajectory.train import TrainOptions, train

    cfg = row_config(name, args)
    out = Path(args.runs) / name
    t0 = time.perf_counter()
    result = train(cfg, train_ds, None, out, TrainOptions(device=args.device, seed=args.seed, resume=True,
                                                          val_samples=0, progress=False))
    train_s = time.perf_counter() - t0
    fit: dict[str, Any] = {}
    if cfg.inference.method == "cxp":
        t1 = time.perf_counter()
        fit = fit_bundle_mixture(result.bundle, train_ds, seed=args.seed,
                                 max_samples=None if args.full else cxp_fit_samples(args),
                                 max_iter=100 if args.full else args.cxp_iter)
        fit["seconds"] = time.perf_counter() - t1
        fit["loglik_history"] = [round(v, 4) for v in fit["loglik_history"]]
    predictor = load_bundle(result.bundle, device="cuda" if torch.cuda.is_available() and args.device != "cpu"
                            else "cpu")
    t2 = time.perf_counter()
    ev = evaluate_predictor(predictor, val_ds, max_samples=None if args.full else args.eval_samples,
                            seed=args.seed, scenarios=val_ds.scenarios)
    return {
        "variant": name, "label": label, "K": cfg.sampling.num_samples, "M": predictor.info["num_modes"],
        "sampling": cfg.sampling.method, "inference": cfg.inference_label, "latent_dim": cfg.latent.dim,
        "train_s": train_s, "train_samples_per_s": result.samples_per_s, "final_train_loss": result.history[-1]
        if result.history else {}, "cxp_fit": fit, "eval_s": time.perf_counter() - t2,
        "metrics": ev["overall"], "per_scenario": ev["per_scenario"], "eval_count": ev["count"], "paper": paper,
    }


def baseline_row(args, val_ds) -> dict[str, Any]:
    from model.trajectory.baselines import ConstantVelocityPredictor
    from model.trajectory.evaluate import evaluate_predictor

    ev = evaluate_predictor(ConstantVelocityPredictor(), val_ds, max_samples=None if args.full else args.eval_samples,
                            seed=args.seed, scenarios=val_ds.scenarios)
    return {"variant": "constant_velocity", "label": "Constant velocity", "K": 1, "M": 1, "metrics": ev["overall"],
            "per_scenario": ev["per_scenario"], "eval_count": ev["count"], "paper": {}}


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.3f}"


def _pair(ours: Any, paper: Any) -> str:
    return f"{_fmt(ours)} ({_fmt(paper)})" if paper is not None else _fmt(ours)


def markdown(results: dict[str, Any]) -> str:
    b = results["budget"]
    lines = [
        "# Table I on INTERACTION (ours, paper in parentheses)",
        "",
        f"Budget ({b['mode']}): {b['train_samples']} training samples x {b['epochs']} epochs, batch "
        f"{b['batch_size']}, lr {b['lr']} ({b.get('lr_schedule', 'constant')}); evaluation on "
        f"{b['eval_samples']} validation samples (held-out recordings); CXP EM <= {b['cxp_em_iter']} iterations on "
        f"the latent pairs of "
        f"{b.get('cxp_fit_samples', b['train_samples'])} training samples; seed {b['seed']}. Summed per-row wall time "
        f"{results.get('wall_s', float('nan')) / 60:.1f} min on a shared {results['environment'].get('machine', '?')}"
        f" CPU ({results['environment'].get('torch_threads', '?')} torch thread per process).",
        *[f"\n{note}" for note in results.get("notes", [])],
        "",
        "| Model | K | M | minADE | minFDE | MR | mixNLL 1s | mixNLL 2s | mixNLL 3s | winNLL 1s | winNLL 2s | "
        "winNLL 3s | P(winner) | ECE |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    from benchmarks.paper_figures import PAPER_TABLE1

    ordered = [results["rows"][v] for v, _, _ in PAPER_TABLE1 if v in results["rows"]]
    for row in [*ordered, *([results["baseline"]] if "baseline" in results else [])]:
        m, p = row["metrics"], row.get("paper", {})
        cells = [row["label"], str(row["K"]), str(row["M"])]
        cells += [_pair(m.get(k), p.get(k)) for k in ("minADE", "minFDE")]
        cells.append(_fmt(m.get("miss")))
        cells += [_pair(m.get(k), p.get(k)) for k in ("nll_mix_1s", "nll_mix_2s", "nll_mix_3s", "nll_win_1s",
                                                        "nll_win_2s", "nll_win_3s")]
        cells += [_fmt(m.get("winner_prob")), _fmt(m.get("ece"))]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "minADE/minFDE in m over the M modes; MR = INTERPRET miss rate; NLLs are 2-D Gaussian NLLs of the ground "
        "truth at 1/2/3 s: mixture-NLL with the mode weights (log-sum-exp), winner-NLL of the min-ADE mode. Raw "
        "sample modes (rows K=M) carry sigma = 1 m and uniform weights; cluster modes their member covariance and "
        "member-share weights; GMM modes the decoded component covariance and the prior weights. P(winner) = mean "
        "weight of the min-ADE mode, ECE = expected calibration error of the mode weights (10 bins).",
    ]
    return "\n".join(lines) + "\n"


def store_row(path: Path, results: dict[str, Any], variant: str, row: dict[str, Any]) -> dict[str, Any]:
    """Merge one finished row into the JSON on disk under a file lock (several processes may fill the table)."""
    with locked(path.with_suffix(".lock")):
        if path.exists():
            stored = json.loads(path.read_text())
            if stored.get("budget") == results["budget"]:
                results["rows"] = {**stored.get("rows", {}), **results["rows"]}
                if "baseline" in stored:
                    results.setdefault("baseline", stored["baseline"])
        if variant == "baseline":
            results["baseline"] = row
        else:
            results["rows"][variant] = row
        # atomic: the other processes read it unlocked when they start (resume_results)
        write_atomic(path, json.dumps(results, indent=2, sort_keys=True, default=float) + "\n")
    return results


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.full and not args.report_only:
        # this CPU: the compact backbone to convergence (benchmarks.table1_compact; same results/table1.json layout)
        from benchmarks import table1_compact

        return table1_compact.main(["--cache", args.cache, "--threads", str(args.threads),
                                    *(["--quick"] if args.quick else [])])
    torch.set_num_threads(args.threads)
    from benchmarks.paper_figures import PAPER_TABLE1
    from model.data.cache import open_split

    budget = budget_of(args)
    if args.quick and args.runs == DEFAULT_RUNS:
        args.runs = DEFAULT_RUNS + "_quick"  # never resume the full run's checkpoints with the smoke budget
    name = "table1_quick" if args.quick else "table1"
    path = RESULTS_DIR / f"{name}.json"
    results: dict[str, Any] = resume_results(path, budget, discard=args.fresh)
    if args.report_only:
        results["wall_s"] = sum(r.get("row_wall_s", 0.0) for r in results["rows"].values())
        if args.note:
            results["notes"] = [*results.get("notes", []), *args.note]
            path.write_text(json.dumps(results, indent=2, sort_keys=True, default=float) + "\n")
        (RESULTS_DIR / f"{name}.md").write_text(markdown(results))
        print(json.dumps({"rows": sorted(results["rows"]), "baseline": "baseline" in results}), flush=True)
        return 0
    results["environment"] = environment()
    results["cache"] = {"path": args.cache, "manifest_counts": json.loads(
        (Path(args.cache) / "manifest.json").read_text()).get("counts", {})}
    train_ds, val_ds = open_split(args.cache, "train"), open_split(args.cache, "val")
    rows = [r for r in PAPER_TABLE1 if not args.rows or r[0] in args.rows]
    rows = rows[::-1] if args.reverse else rows
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    for variant, label, paper in rows:
        if variant in results["rows"]:
            print(f"[table1] {label}: done, skipped", flush=True)
            continue
        if not claim(Path(args.runs) / f"{variant}.claim"):
            print(f"[table1] {label}: being trained by another process, skipped", flush=True)
            continue
        t0 = time.perf_counter()
        row = run_row(variant, label, paper, args, train_ds, val_ds)
        row["row_wall_s"] = time.perf_counter() - t0
        results = store_row(path, results, variant, row)
        m = row["metrics"]
        print(f"[table1] {label}: minADE {m['minADE']:.3f} minFDE {m['minFDE']:.3f} "
              f"({row['train_s']:.0f} s train, {row['train_samples_per_s']:.1f} samples/s)", flush=True)
    if "baseline" not in results:
        results = store_row(path, results, "baseline", baseline_row(args, val_ds))
    results["wall_s"] = sum(r.get("row_wall_s", 0.0) for r in results["rows"].values())
    (RESULTS_DIR / f"{name}.md").write_text(markdown(results))
    write_result(name, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
