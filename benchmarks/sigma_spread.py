"""The spread of the decoded prior sigma points at inference (`inference.sigma_spread`): accuracy of the sigma rows.

    python -m benchmarks.sigma_spread [--quick] --bundles LABEL=BUNDLE_OR_JOB ... [--spreads 6 6.5 7 8]
        [--cache C] [--threads 2]

The paper decodes the prior's 2D + 1 sigma points at mean +- sqrt(D + lambda) std (lambda = 0: sqrt(32) = 5.66 std
for D = 32), the spread they were trained at. Nothing in the losses ties the decoded points' spread to the futures'
(REC-dist and the clusters losses score their mean or their clusters), so the training spread need not be the best
one at inference. Per bundle (untempered and unmerged, since a temperature is fitted at one spread), `cuae
evaluate`'s scoring (`evaluate_predictor`) of the bundle's own predictor at each spread of the grid and at the
training spread (`0`):
- on the selection samples (6 training recordings held out of training, table1_report's calibration split): every
  spread's minADE / minFDE / miss rate / NLL;
- the spread is chosen there alone, by a rule fixed before any held-out figure was read: the lowest selection
  minADE (Table I's first metric), the training spread when none is lower;
- on the held-out samples (the 16 reported recordings): the training and the chosen spread's figures, with the
  paired-bootstrap 95 % intervals of the minADE and minFDE differences.

Writes benchmarks/results/sigma_spread.json (`bundles.<label>.{selection.<spread>, chosen_spread, heldout}`) and
sigma_spread.md. `cuae calibrate --sigma-spread S` sets a chosen spread on a bundle.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.collected import add_split_flags, check_grid, open_split, parse_bundles, quick_sizes, refuse_fitted
from benchmarks.common import publish
from benchmarks.verdicts import fmt
from model.trajectory.config import check_spread

DEFAULT_CACHE = "/work/cache/interaction_s10"
KEYS = ("minADE", "minFDE", "miss", "nll_mix_3s", "nll_win_3s", "brier", "ece_top")


def first(ds: Any, n: int) -> Any:
    """The first n samples of a dataset (table1_compact's view over indices)."""
    from benchmarks.table1_compact import IndexedView

    return IndexedView(ds, np.arange(min(n, len(ds))))


def training_spread(predictor: Any) -> float:
    """The stds the predictor's sigma points were trained at, sqrt(D + sampling.sigma_lambda) (what spread 0 means)."""
    cfg = predictor.model.cfg
    return math.sqrt(cfg.latent.dim + cfg.sampling.sigma_lambda)


def at_spread(predictor: Any, spread: float) -> Any:
    """The predictor with its inference sigma spread set (0: the training spread)."""
    cfg = predictor.model.cfg
    predictor.model.cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, sigma_spread=spread))
    return predictor


def scored(predictor: Any, ds: Any, spread: float) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """`cuae evaluate`'s overall figures at `spread` and the per-sample minADE / minFDE."""
    from model.trajectory.evaluate import evaluate_predictor

    ev = evaluate_predictor(at_spread(predictor, spread), ds, batch_size=256, cxp_nll=False, keep_per_sample=True)
    return ({k: float(ev["overall"][k]) for k in KEYS if k in ev["overall"]},
            {k: np.asarray(ev["per_sample"][k]) for k in ("minADE", "minFDE")})


def chosen_spread(selection: dict[str, dict[str, float]]) -> float:
    """The rule: the spread of lowest selection minADE; the training spread (0) unless one is strictly lower."""
    best = min(selection, key=lambda s: (selection[s]["minADE"], s != "0.0"))
    return float(best)


def analyse(predictor: Any, sel: Any, val: Any, spreads: list[float], resamples: int) -> dict[str, Any]:
    """Every spread's selection figures, the chosen spread, and the held-out figures of it and of the training one."""
    from benchmarks.gmm_loss import paired_ci

    training = training_spread(predictor)
    selection: dict[str, dict[str, float]] = {}
    for s in sorted({0.0, *spreads}):
        t0 = time.perf_counter()
        selection[str(s)] = scored(predictor, sel, s)[0]
        print(f"  selection, spread {s or training:.2f}: minADE {selection[str(s)]['minADE']:.4f} "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    chosen = chosen_spread(selection)
    paper, paper_ps = scored(predictor, val, 0.0)
    out: dict[str, Any] = {"training_spread": training, "selection": selection, "chosen_spread": chosen,
                           "heldout": {"samples": len(val), "training": paper}}
    if chosen != 0.0:
        best, best_ps = scored(predictor, val, chosen)
        out["heldout"] |= {"chosen": best, **{f"{k}_diff": paired_ci(best_ps[k], paper_ps[k], resamples)
                                              for k in ("minADE", "minFDE")}}
    at_spread(predictor, 0.0)
    return out


def markdown(result: dict[str, Any]) -> str:
    lines = ["# The inference spread of the decoded sigma points", "", f"`{result['command']}`", "",
             "Per bundle: selection figures per spread (0 = the training spread), the chosen spread (lowest selection "
             "minADE, fixed before any held-out figure was read, **bold**), and on the held-out samples the training "
             "and chosen spread with paired-bootstrap 95 % intervals of the differences (chosen - training).", ""]
    for label, b in result["bundles"].items():
        lines += [f"## {label}", "", f"`{b['bundle']}`; training spread {b['training_spread']:.3f} std", "",
                  "| spread (std) | selection minADE | minFDE | miss | NLL 3 s |", "|---|---|---|---|---|"]
        for s, v in b["selection"].items():
            name = f"{float(s) or b['training_spread']:.2f}" + (" (training)" if float(s) == 0.0 else "")
            if float(s) == b["chosen_spread"]:
                name = f"**{name}**"
            lines.append(f"| {name} | {fmt(v['minADE'])} | {fmt(v['minFDE'])} | {fmt(v['miss'])} | "
                         f"{fmt(v['nll_mix_3s'])} |")
        h = b["heldout"]
        lines += ["", f"Held out ({h['samples']} samples):", "", "| spread | minADE | minFDE | miss | NLL 3 s |",
                  "|---|---|---|---|---|"]
        for name, v in (("training", h["training"]), ("chosen", h.get("chosen"))):
            if v is not None:
                lines.append(f"| {name} | {fmt(v['minADE'])} | {fmt(v['minFDE'])} | {fmt(v['miss'])} | "
                             f"{fmt(v['nll_mix_3s'])} |")
        for k in ("minADE", "minFDE"):
            if f"{k}_diff" in h:
                d = h[f"{k}_diff"]
                lines.append(f"\n{k} chosen - training: {d['diff']:+.4f} [{d['ci95'][0]:+.4f}, {d['ci95'][1]:+.4f}] "
                             f"({d['verdict']})")
        lines.append("")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sigma_spread", description=__doc__.split("\n\n")[0])
    p.add_argument("--bundles", nargs="+", required=True, metavar="LABEL=BUNDLE")
    p.add_argument("--spreads", type=float, nargs="+", default=[6.0, 6.5, 7.0, 8.0],
                   help="stds (the training spread is always in)")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    add_split_flags(p, "score")
    p.add_argument("--quick", action="store_true", help="300 samples of each split, spread 7 only, 50 resamples")
    p.add_argument("--name", default="sigma_spread")
    args = p.parse_args(argv)
    check_grid(p, "--spreads", args.spreads, check_spread, "stds")
    if args.quick:
        quick_sizes(args)
        args.spreads = [7.0]
    return args


def load(bundle: Path, prog: str, flag: str = "--bundles") -> Any:
    """The bundle's predictor; exit 2 with one line when its weights are tempered or its modes merged (both were
    fitted at one spread) or it does not decode sigma points."""
    from model.trajectory.bundle import load_bundle

    predictor = load_bundle(bundle)
    cfg = predictor.model.cfg
    why = ("it samples randomly, not sigma points" if cfg.sampling.method != "sigma"
           else "CXP conditions on its prior points (its mixture was fitted at the training spread)"
           if cfg.inference.method == "cxp" else None)
    try:
        refuse_fitted(bundle, cfg.inference)  # a temperature or merge radius fitted at one spread
    except ValueError as exc:
        why = str(exc)
    if why is not None:
        print(f"{prog}: {flag} {bundle}: {why}", file=sys.stderr, flush=True)
        raise SystemExit(2)
    return predictor


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    every = 10**9
    out: dict[str, Any] = {}
    for label, bundle in parse_bundles(args.bundles, "sigma_spread").items():
        predictor = load(bundle, "sigma_spread")
        sample = predictor.model.cfg.sample
        sel, val = (first(open_split(args.cache, split, sample), n or every)
                    for split, n in (("selection", args.selection_samples), ("val", args.heldout_samples)))
        print(f"{label}: {bundle}", file=sys.stderr, flush=True)
        out[label] = {"bundle": str(bundle), **analyse(predictor, sel, val, args.spreads, args.resamples)}
    publish(args.name, "sigma_spread", argv, {"bundles": out}, markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
