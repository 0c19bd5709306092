"""Temperature calibration of the mode weights: w_m ∝ w_m^(1/T), with T fitted on held-out *training* recordings.

The weights of the +clusters (cluster sizes), CXP and GMM rows forecast "mode m is the winner" (the min-ADE mode,
model.metrics.mode_winner, the definition of the top-mode ECE and of the Brier score). Trained as the paper trains
them, they come out over-confident or under-confident as a whole (Table I: top-mode ECE 0.08-0.18); one temperature,
fitted by minimising the winner's categorical NLL (a proper score, convex in 1/T), rescales them without changing the
modes, their order or any minADE/minFDE. T = 1 (`inference.weight_temperature`, the default) is the paper's weights.

The fit must never see the reported split: `fit_temperature` gets the weights and winners of samples the caller
chose (benchmarks.table1_report: the selection recordings held out of training; `cuae calibrate --split train`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from model.data.batch import TrajectoryBatch
from model.metrics import mode_winner
from model.types import ModePrediction

BETA_RANGE = (0.02, 20.0)  # 1/T searched in [1/50, 20]


class _Dataset(Protocol):
    def __len__(self) -> int: ...

    def get_batch(self, indices: np.ndarray) -> TrajectoryBatch: ...


def temper(prob: torch.Tensor, temperature: float) -> torch.Tensor:
    """prob (B, M) -> prob^(1/T) renormalised per row (zero weights stay zero; T = 1 returns `prob` itself)."""
    if not temperature > 0 or not math.isfinite(temperature):
        raise ValueError(f"inference.weight_temperature must be a positive number; got {temperature}")
    if temperature == 1.0:
        return prob
    log_p = torch.log(prob.clamp_min(0)) / temperature
    return torch.softmax(log_p, dim=-1).to(prob.dtype)


def tempered(pred: ModePrediction, temperature: float) -> ModePrediction:
    """`pred` with its weights tempered (modes, covariances and method unchanged)."""
    if temperature == 1.0:
        return pred
    return dataclasses.replace(pred, prob=temper(pred.prob, temperature))


def winner_nll(log_prob: np.ndarray, winner: np.ndarray, beta: float) -> float:
    """Mean -log softmax(beta * log w)[winner] over the samples (log_prob (N, M), -inf for zero weights)."""
    scaled = beta * log_prob
    top = np.max(scaled, axis=1, keepdims=True)
    lse = top[:, 0] + np.log(np.exp(scaled - top).sum(1))
    return float(np.mean(lse - scaled[np.arange(len(winner)), winner]))


def winner_log_prob(prob: np.ndarray, winner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log w (N', M), winner (N',)) of the samples whose winner has a non-zero weight (a zero-weight winner has an
    infinite NLL at any T); prob (N, M) rows of weights, winner (N,) indices."""
    prob = np.asarray(prob, dtype=np.float64)
    winner = np.asarray(winner, dtype=np.int64)
    if prob.ndim != 2 or winner.shape != (prob.shape[0],) or prob.shape[0] == 0:
        raise ValueError(f"fit_temperature: need prob (N, M) and winner (N,), N > 0; got {prob.shape}, {winner.shape}")
    with np.errstate(divide="ignore"):
        log_prob = np.log(prob / prob.sum(1, keepdims=True))
    keep = np.isfinite(log_prob[np.arange(len(winner)), winner])
    return log_prob[keep], winner[keep]


def fit_temperature(prob: np.ndarray, winner: np.ndarray, iters: int = 80) -> float:
    """The T minimising the winner's mean categorical NLL under prob^(1/T) (golden-section search on log(1/T); the
    objective is convex in 1/T); prob (N, M) rows of weights, winner (N,) indices. Deterministic."""
    log_prob, winner = winner_log_prob(prob, winner)
    if len(winner) == 0:
        return 1.0
    lo, hi = (math.log(b) for b in BETA_RANGE)
    ratio = (math.sqrt(5.0) - 1.0) / 2.0

    def f(log_beta: float) -> float:
        return winner_nll(log_prob, winner, math.exp(log_beta))

    a, b = lo + (1 - ratio) * (hi - lo), lo + ratio * (hi - lo)
    fa, fb = f(a), f(b)
    for _ in range(iters):
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = lo + (1 - ratio) * (hi - lo)
            fa = f(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + ratio * (hi - lo)
            fb = f(b)
    return float(1.0 / math.exp((lo + hi) / 2.0))


def fit_indices(size: int, n: int, seed: int | None) -> np.ndarray:
    """The indices of the samples a fit uses out of `size`: a seeded draw of n without replacement over all of them
    (sorted), or the first n when `seed` is None (for a caller whose view is shuffled already). A split's samples run
    recording by recording, so its first n are one or two recordings of one scenario."""
    if n >= size:
        return np.arange(size)
    if seed is None:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(size, size=n, replace=False))


def collect_weights(
    predict: Callable[[TrajectoryBatch], ModePrediction], ds: _Dataset, n: int, batch_size: int = 256,
    seed: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(prob (N, M), winner (N,)) of n samples of `ds` (`fit_indices`) under `predict` (which must not temper)."""
    probs, winners = [], []
    idx = fit_indices(len(ds), n, seed)
    for start in range(0, len(idx), batch_size):
        batch = ds.get_batch(idx[start : start + batch_size])
        pred = predict(batch)
        probs.append(pred.prob.double().cpu().numpy())
        winners.append(mode_winner(pred.xy.double().cpu(), batch.fut_xy.double(), batch.fut_mask).numpy())
    return np.concatenate(probs), np.concatenate(winners)


def fit_predictor_temperature(predictor: Any, ds: _Dataset, n: int, seed: int | None = None) -> dict[str, Any]:
    """Fit the weight temperature of a TrajectoryPredictor on n samples of `ds` (`fit_indices`), from its untempered
    weights (the predictor is left as it was); returns {temperature, samples, winner_nll before/after}."""
    cfg = predictor.model.cfg
    predictor.model.cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, weight_temperature=1.0))
    try:
        prob, winner = collect_weights(predictor.predict, ds, n, seed=seed)
    finally:
        predictor.model.cfg = cfg
    temperature = fit_temperature(prob, winner)
    log_prob, scored = winner_log_prob(prob, winner)
    return {"temperature": temperature, "samples": int(len(winner)),
            "winner_nll_before": winner_nll(log_prob, scored, 1.0),
            "winner_nll_after": winner_nll(log_prob, scored, 1.0 / temperature)}


def calibrate_predictor(predictor: Any, ds: _Dataset, n: int, seed: int | None = None) -> dict[str, Any]:
    """fit_predictor_temperature, then set the temperature on the predictor's config (in place)."""
    summary = fit_predictor_temperature(predictor, ds, n, seed)
    cfg = predictor.model.cfg
    new_cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, weight_temperature=summary["temperature"]))
    predictor.model.cfg = new_cfg
    predictor.cfg = new_cfg
    return summary


def calibrate_bundle(bundle: str | Path, ds: _Dataset, n: int, seed: int | None = None,
                     merge_radius_m: float | None = None, sigma_spread: float | None = None) -> dict[str, Any]:
    """Fit the weight temperature of a bundle on `ds` (held-out training recordings, never the reported split) and
    rewrite the bundle with it in its config (inference.weight_temperature) and the fit in its metrics.
    merge_radius_m / sigma_spread: first set inference.merge_radius_m (model.trajectory.mode_merge) / the inference
    sigma-point spread (inference.sigma_spread), so that T is fitted on the modes the bundle will serve; None keeps
    the bundle's."""
    from model.trajectory.bundle import load_model, save_bundle
    from model.trajectory.predictor import TrajectoryPredictor

    model, mixture, manifest, _ = load_model(bundle)
    if model.cfg.inference.method == "raw":
        raise ValueError(f"{bundle}: variant {model.cfg.name} has uniform weights (raw samples): nothing to calibrate")
    changes = {k: v for k, v in (("merge_radius_m", merge_radius_m), ("sigma_spread", sigma_spread)) if v is not None}
    model.cfg = model.cfg.replace(inference=dataclasses.replace(model.cfg.inference, **changes))
    predictor = TrajectoryPredictor(model, mixture)
    summary = {**calibrate_predictor(predictor, ds, n, seed), "sample_seed": seed,
               "merge_radius_m": model.cfg.inference.merge_radius_m, "sigma_spread": model.cfg.inference.sigma_spread}
    extra = manifest.get("extra", {})
    metrics = {**extra.get("metrics", {}), "weight_calibration": summary}
    save_bundle(bundle, predictor.model, predictor.model.cfg, mixture=mixture,
                data_manifest=extra.get("data_manifest"), metrics=metrics)
    return summary
