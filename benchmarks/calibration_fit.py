"""How much selection data the mode-weight temperature needs, and how far one temperature can calibrate a row.

    python -m benchmarks.calibration_fit [--quick] --bundles LABEL=BUNDLE_OR_JOB ... [--cache C] [--work W]
        [--fit-samples 1500 5000 0] [--threads 2]

benchmarks.table1_report fits the temperature T of the weighted rows (model/trajectory/calibration.py) on the first
1,500 of the seeded shuffle of the selection recordings (6 training recordings held out of training, 13,595 samples)
and reports the top-mode ECE of the tempered weights on the held-out recordings. This benchmark asks whether that
fit is the limit: per bundle it collects the untempered weights and the winner of every selection sample and of every
held-out sample once (cached in W, the expensive part: one prediction pass each), then, on the held-out samples,
scores the paper's weights (T = 1) and the weights tempered by the T fitted on the first n selection samples for each
n of --fit-samples (0: all), each with a bootstrap 95 % interval of the ECE over held-out samples; the spread of T
over bootstrap resamples of n selection samples (how noisy one fit is); and, as a diagnostic that is never a choice,
the T that minimises the winner NLL on the held-out samples themselves (the best one temperature can do there).
Split by motion: the ECE of standing targets (speed < 0.5 m/s at t0, whose near-stationary modes lie centimetres
apart, so that which of them is the min-ADE winner is noise) and of moving ones, under one temperature and under
two (one per regime, each fitted on that regime's selection samples).

Writes benchmarks/results/calibration_fit.json (`bundles.<label>.fits.<n>.{temperature, ece_top, ece_ci95, brier,
winner_nll}`) and calibration_fit.md.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from benchmarks.collected import STANDING_MPS, add_split_flags, bundle_splits, quick_sizes
from benchmarks.common import publish
from benchmarks.verdicts import fmt
from model.metrics import top_mode_ece, top_mode_scores
from model.trajectory.calibration import fit_temperature, temper, winner_log_prob, winner_nll

DEFAULT_CACHE = "/work/cache/interaction_s10"
DEFAULT_WORK = "/work/runs/calibration_fit"
ECE_TARGET = 0.05


def scores(prob: np.ndarray, winner: np.ndarray, temperature: float) -> dict[str, np.ndarray]:
    """Per-sample top-mode probability, top-mode hit and Brier score of prob (N, M) tempered by T; winner (N,)."""
    p = temper(torch.as_tensor(prob, dtype=torch.float64), temperature)
    s = top_mode_scores(p / p.sum(1, keepdim=True), torch.as_tensor(winner, dtype=torch.int64))
    return {k: v.numpy() for k, v in s.items()}


def ece_interval(top_prob: np.ndarray, top_hit: np.ndarray, resamples: int, seed: int) -> list[float]:
    """Bootstrap 95 % interval of the top-mode ECE over the samples (seeded)."""
    rng = np.random.default_rng(seed)
    n = len(top_prob)
    draws = [top_mode_ece(top_prob[i], top_hit[i]) for i in (rng.integers(0, n, n) for _ in range(resamples))]
    return [float(np.quantile(draws, 0.025)), float(np.quantile(draws, 0.975))]


def scored_at(prob: np.ndarray, winner: np.ndarray, temperature: float, resamples: int, seed: int) -> dict[str, Any]:
    """The held-out figures of one temperature: ECE (with its interval), Brier and winner NLL."""
    s = scores(prob, winner, temperature)
    log_prob, kept = winner_log_prob(prob, winner)
    return {"temperature": float(temperature), "ece_top": top_mode_ece(s["top_prob"], s["top_hit"]),
            "ece_ci95": ece_interval(s["top_prob"], s["top_hit"], resamples, seed),
            "brier": float(s["brier"].mean()), "winner_nll": winner_nll(log_prob, kept, 1.0 / temperature)}


def fit_spread(prob: np.ndarray, winner: np.ndarray, n: int, resamples: int, seed: int) -> dict[str, float]:
    """T fitted on `resamples` bootstrap draws of n of the given samples: its 2.5 / 50 / 97.5 % quantiles."""
    rng = np.random.default_rng(seed)
    ts = [fit_temperature(prob[i], winner[i]) for i in (rng.integers(0, len(prob), n) for _ in range(resamples))]
    q = np.quantile(ts, [0.025, 0.5, 0.975])
    return {"n": int(n), "resamples": int(resamples), "t_q025": float(q[0]), "t_median": float(q[1]),
            "t_q975": float(q[2])}


def tempered_by_regime(prob: np.ndarray, winner: np.ndarray, standing: np.ndarray, t_standing: float,
                       t_moving: float) -> dict[str, np.ndarray]:
    """`scores` with one temperature for the standing targets and another for the moving ones."""
    out = {k: np.zeros(len(winner)) for k in ("top_prob", "top_hit", "brier")}
    for mask, t in ((standing, t_standing), (~standing, t_moving)):
        if mask.any():
            for k, v in scores(prob[mask], winner[mask], t).items():
                out[k][mask] = v
    return out


def regime_eces(s: dict[str, np.ndarray], standing: np.ndarray) -> dict[str, float | None]:
    """Top-mode ECE of all, the standing and the moving targets."""
    return {"all": top_mode_ece(s["top_prob"], s["top_hit"]),
            "standing": top_mode_ece(s["top_prob"][standing], s["top_hit"][standing]),
            "moving": top_mode_ece(s["top_prob"][~standing], s["top_hit"][~standing])}


def by_motion(sel: tuple[np.ndarray, np.ndarray], val: tuple[np.ndarray, np.ndarray], sel_standing: np.ndarray,
              val_standing: np.ndarray, resamples: int, seed: int) -> dict[str, Any]:
    """The held-out ECE of standing and moving targets under the paper's weights, one temperature and two (one per
    regime, each fitted on that regime's selection samples)."""
    (p_sel, w_sel), (p_val, w_val) = sel, val
    t_one = fit_temperature(p_sel, w_sel)
    t_stand = fit_temperature(p_sel[sel_standing], w_sel[sel_standing]) if sel_standing.any() else 1.0
    t_move = fit_temperature(p_sel[~sel_standing], w_sel[~sel_standing]) if (~sel_standing).any() else 1.0
    two = tempered_by_regime(p_val, w_val, val_standing, t_stand, t_move)
    return {"standing_mps": STANDING_MPS, "standing_share": {"selection": float(sel_standing.mean()),
                                                             "heldout": float(val_standing.mean())},
            "paper_weights": regime_eces(scores(p_val, w_val, 1.0), val_standing),
            "one_temperature": {"temperature": t_one, **regime_eces(scores(p_val, w_val, t_one), val_standing)},
            "two_temperatures": {"t_standing": t_stand, "t_moving": t_move, **regime_eces(two, val_standing),
                                 "ece_ci95": ece_interval(two["top_prob"], two["top_hit"], resamples, seed),
                                 "brier": float(two["brier"].mean())}}


def analyse(sel: tuple[np.ndarray, np.ndarray], val: tuple[np.ndarray, np.ndarray], fit_samples: list[int],
            resamples: int, seed: int) -> dict[str, Any]:
    """Every figure of one bundle from its selection and held-out (prob, winner) pairs."""
    (p_sel, w_sel), (p_val, w_val) = sel, val
    fits: dict[str, Any] = {"paper_weights": scored_at(p_val, w_val, 1.0, resamples, seed)}
    spreads = []
    for n in fit_samples:
        n_used = len(w_sel) if n <= 0 or n > len(w_sel) else n
        key = "all" if n_used == len(w_sel) else str(n_used)
        t = fit_temperature(p_sel[:n_used], w_sel[:n_used])
        fits[key] = {**scored_at(p_val, w_val, t, resamples, seed), "fit_samples": int(n_used)}
        if n_used < len(w_sel):
            spreads.append(fit_spread(p_sel, w_sel, n_used, min(resamples, 100), seed))
    oracle_t = fit_temperature(p_val, w_val)
    sel_scores = scores(p_sel, w_sel, 1.0)
    return {"selection_samples": int(len(w_sel)), "heldout_samples": int(len(w_val)), "fits": fits,
            "fit_spread": spreads,
            "selection_ece_paper_weights": top_mode_ece(sel_scores["top_prob"], sel_scores["top_hit"]),
            "heldout_oracle": scored_at(p_val, w_val, oracle_t, resamples, seed)}


def gather_weights(predictor: Any, ds: Any, n: int) -> dict[str, np.ndarray]:
    """(prob, winner) of the first n samples of `ds` under the predictor's untempered weights
    (`benchmarks.collected` caches them per bundle and split)."""
    from model.trajectory.calibration import collect_weights

    prob, winner = collect_weights(predictor.predict, ds, n)
    return {"prob": prob, "winner": winner}


def markdown(result: dict[str, Any]) -> str:
    lines = ["# Mode-weight temperature: fit size and the best one temperature does", "",
             f"Command: `{result['command']}`. Held-out: the 16 reported recordings; selection: 6 training "
             "recordings held out of training (the temperature's only data). The last column is a diagnostic "
             "fitted on the held-out samples themselves (never a choice).", "",
             "| bundle | paper weights: ECE | fit on n selection samples: T, ECE [95 % CI] | T's 95 % spread at that n "
             "| held-out oracle T, ECE |", "|---|---|---|---|---|"]
    for label, b in result["bundles"].items():
        fits = [(k, v) for k, v in b["fits"].items() if k != "paper_weights"]
        spread = {str(s["n"]): s for s in b["fit_spread"]}
        cells = "<br>".join(f"n = {k}: T = {v['temperature']:.2f}, {v['ece_top']:.3f} [{v['ece_ci95'][0]:.3f}, "
                            f"{v['ece_ci95'][1]:.3f}]" for k, v in fits)
        spreads = "<br>".join(f"n = {k}: [{s['t_q025']:.2f}, {s['t_q975']:.2f}]" for k, s in spread.items()) or "-"
        paper, oracle = b["fits"]["paper_weights"], b["heldout_oracle"]
        lines.append(f"| {label} | {paper['ece_top']:.3f} [{paper['ece_ci95'][0]:.3f}, {paper['ece_ci95'][1]:.3f}] "
                     f"| {cells} | {spreads} | T = {oracle['temperature']:.2f}, {oracle['ece_top']:.3f} |")
    lines += ["", f"## Standing (speed < {STANDING_MPS} m/s at t0) and moving targets", "",
              "Held-out top-mode ECE of all / standing / moving targets; the two temperatures are fitted on the "
              "selection samples of each regime.", "",
              "| bundle | standing share (selection / held-out) | paper weights | one T | two T: T standing, T moving "
              "| two T: ECE [95 % CI] |", "|---|---|---|---|---|---|"]
    for label, b in result["bundles"].items():
        m = b["by_motion"]
        share, two = m["standing_share"], m["two_temperatures"]
        lines.append(f"| {label} | {share['selection']:.3f} / {share['heldout']:.3f} | {_eces(m['paper_weights'])} "
                     f"| {_eces(m['one_temperature'])} (T = {m['one_temperature']['temperature']:.2f}) "
                     f"| {two['t_standing']:.2f}, {two['t_moving']:.2f} | {_eces(two)} "
                     f"[{two['ece_ci95'][0]:.3f}, {two['ece_ci95'][1]:.3f}] |")
    return "\n".join(lines) + "\n"


def _eces(e: dict[str, Any]) -> str:
    return " / ".join(fmt(e[k]) for k in ("all", "standing", "moving"))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.calibration_fit", description=__doc__.split("\n\n")[0])
    p.add_argument("--bundles", nargs="+", required=True, metavar="LABEL=BUNDLE")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--work", default=DEFAULT_WORK, help="the collected weights (outside the repository)")
    p.add_argument("--fit-samples", type=int, nargs="+", default=[1500, 5000, 0], help="0: all selection samples")
    add_split_flags(p, "collect")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="300 samples of each split, 50 resamples")
    p.add_argument("--name", default="calibration_fit")
    args = p.parse_args(argv)
    if args.quick:
        quick_sizes(args)
        args.fit_samples = [100, 0]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out: dict[str, Any] = {}
    for label, bundle, sel_arrays, val_arrays, stands in bundle_splits(args, gather_weights, "calibration_fit"):
        sel, val = (sel_arrays["prob"], sel_arrays["winner"]), (val_arrays["prob"], val_arrays["winner"])
        out[label] = {"bundle": str(bundle), **analyse(sel, val, args.fit_samples, args.resamples, args.seed),
                      "by_motion": by_motion(sel, val, *stands, args.resamples, args.seed)}
    publish(args.name, "calibration_fit", argv, {"ece_target": ECE_TARGET, "bundles": out}, markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
