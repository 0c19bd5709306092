"""The GMM-CUAE loss variants of the convergence issue, measured on the compact backbone and chosen by validation.

    python -m benchmarks.gmm_loss [--quick] [--cache C] [--runs R] [--rounds N] [--round-samples S]

The paper's GMM loss (model/trajectory/losses.py) sums the component KL over all components, does not detach the
posterior weights in the weight KL, and adds KL(w || onehot(winner)); the authors' code takes the winner's component
KL only, detaches the weights and uses KL(onehot || w)/C. Every variant trains `gmm_cuae_compact` from the same
initial weights on the same samples (same seed, same rounds), and is scored on the selection recordings (6 seeded
training recordings held out of training, as benchmarks.table1_compact; the reported recordings are never used):
minADE / minFDE of the 6 GMM modes, and the top-mode ECE of their weights. Resumable variant by variant (each
run directory keeps its checkpoints); writes benchmarks/results/gmm_loss.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import environment, write_result

DEFAULT_CACHE = "/work/cache/interaction_s10"
DEFAULT_RUNS = "/work/runs/gmm_loss"
# name -> the three GMM loss switches (model/trajectory/config.py LossConfig); each variant changes the paper's
PAPER = {"gmm_component_kl": "all", "gmm_weight_kl_detach": False, "gmm_onehot_kl": "weights_to_onehot"}
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": PAPER,
    "authors": {"gmm_component_kl": "winner", "gmm_weight_kl_detach": True, "gmm_onehot_kl": "onehot_to_weights"},
    "winner_kl": {**PAPER, "gmm_component_kl": "winner"},
    "detached_weights": {**PAPER, "gmm_weight_kl_detach": True},
    "no_onehot": {**PAPER, "gmm_onehot_kl": "none"},
}


def variant_config(name: str, rounds: int, round_samples: int):
    from model.trajectory.config import get_variant

    cfg = get_variant("gmm_cuae_compact")
    return cfg.replace(loss=dataclasses.replace(cfg.loss, **VARIANTS[name]),
                       train=dataclasses.replace(cfg.train, epochs=rounds, round_samples=round_samples))


def train_variant(name: str, args: argparse.Namespace, train_view, sel_view) -> dict[str, Any]:
    from model.trajectory.train import TrainOptions, train

    out = Path(args.runs) / name
    done = out / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    cfg = variant_config(name, args.rounds, args.round_samples)
    t0 = time.perf_counter()
    result = train(cfg, train_view, sel_view, out, TrainOptions(device="cpu", seed=0, resume=True,
                                                                 val_samples=args.selection_samples, progress=False))
    summary = {"variant": name, "loss": VARIANTS[name], "rounds": len(result.history),
               "train_s": time.perf_counter() - t0, "selection_minADE_curve": [h["val_minADE"] for h in result.history],
               "best_bundle": str(result.best_bundle)}
    done.write_text(json.dumps(summary, indent=2))
    return summary


def score(bundle: str, sel_view, n: int) -> tuple[dict[str, Any], np.ndarray]:
    """The overall selection metrics of a bundle and its per-sample minADE (the same seeded samples for all)."""
    from model.trajectory.bundle import load_bundle
    from model.trajectory.evaluate import evaluate_predictor

    ev = evaluate_predictor(load_bundle(bundle), sel_view, max_samples=n, cxp_nll=False, keep_per_sample=True)
    overall = {k: ev["overall"][k] for k in ("minADE", "minFDE", "miss", "nll_mix_3s", "ece_top", "brier")}
    return overall, ev["per_sample"]["minADE"]


def paired_ci(a: np.ndarray, b: np.ndarray, resamples: int = 1000) -> dict[str, Any]:
    """Mean of a - b with its paired-bootstrap 95 % interval (benchmarks.table1_report's rule and verdict)."""
    from benchmarks.table1_report import bootstrap_indices, interval
    from benchmarks.verdicts import verdict

    diff = a - b
    ci = interval(diff, bootstrap_indices(len(diff), resamples))
    return {"diff": float(diff.mean()), "ci95": ci, "verdict": verdict(ci)}


def main(argv: list[str] | None = None) -> int:
    from benchmarks.table1_compact import open_data
    from model.trajectory.config import get_variant

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="two variants, a smoke budget, own runs dir")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--runs", default=DEFAULT_RUNS)
    p.add_argument("--variants", nargs="*", default=list(VARIANTS))
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--round-samples", type=int, default=8000)
    p.add_argument("--selection-samples", type=int, default=1000)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    unknown = sorted(set(args.variants) - set(VARIANTS))
    if unknown:
        p.error(f"--variants: unknown {unknown}; known {sorted(VARIANTS)}")
    if args.quick:
        args.runs, args.variants, args.rounds, args.round_samples, args.selection_samples = (
            DEFAULT_RUNS + "_quick", ["paper", "authors"], 1, 128, 64)
    torch.set_num_threads(args.threads)
    train_view, sel_view = open_data(args.cache, get_variant("gmm_cuae_compact").sample)
    rows: dict[str, Any] = {}
    per_sample: dict[str, np.ndarray] = {}
    for name in args.variants:
        summary = train_variant(name, args, train_view, sel_view)
        overall, per_sample[name] = score(summary["best_bundle"], sel_view, args.selection_samples)
        rows[name] = {**summary, "loss": VARIANTS[name], "selection": overall}
        print(f"[gmm_loss] {name}: selection minADE {overall['minADE']:.3f}", flush=True)
    if "paper" in per_sample:  # "variant beats the paper's loss": the interval of mean(variant) - mean(paper)
        for name in rows:
            if name != "paper":
                rows[name]["minADE_vs_paper"] = paired_ci(per_sample[name], per_sample["paper"])
    best = min(rows, key=lambda k: rows[k]["selection"]["minADE"])
    result = {"config": "gmm_cuae_compact", "rounds": args.rounds, "round_samples": args.round_samples,
              "selection_samples": args.selection_samples, "scored_on": "selection recordings (held out of training)",
              "variants": rows, "best_by_selection_minADE": best, "quick": args.quick, "environment": environment()}
    write_result("gmm_loss_quick" if args.quick else "gmm_loss", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
