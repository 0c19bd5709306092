"""Scoring against a known future distribution: simulated samples whose true alternatives are in the cache.

Per sample the cache holds {(route r, p_r, y_r)} (model.data.simulate, model.data.cache.ALT_FIELDS). Routes whose
futures end within 2 m of each other are one outcome over the horizon and are merged first
(model.metrics.merge_close_alternatives), so a car still far from its junction has one alternative, not three equal
ones. Then, per predictor: route recall (share of alternatives with p_r >= 0.1 that a mode reaches within 2 m FDE),
route-weight total variation, the true-distribution NLL at 1/2/3 s, and minADE/minFDE against the observed future;
overall and over the "multimodal" samples (two or more distinct alternatives). Where the cache also holds each
route's redrawn rollouts (`simulate --redraws N`: the car's hidden IDM behaviour drawn again), the rollout recall
(each eligible route counts the share of its N rollouts a mode reaches) and the rollout NLL (sum_r p_r / N x
mixture NLL of each rollout at 3 s) score against that spread too: the one rollout per route is a single draw of it.
Every missed route gets one cause (model.metrics.route_miss_causes: no mode on it, or its nearest own mode ends
behind, ahead or beside it), counted per split under `misses`.

`PerfectRoutePredictor` is the ceiling: the merged alternatives themselves as modes, weighted by their true
probabilities, with the constant-velocity baseline's covariance (a stated choice; the truth has none).
`RedrawOraclePredictor` knows the route and the spawn distribution of the hidden behaviour: each route's redrawn
rollouts as its modes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from model.data.batch import TrajectoryBatch
from model.data.cache import ALT_REDRAWN
from model.metrics import (
    MISS_CAUSES,
    NLL_STEPS,
    flatten_rollouts,
    merge_close_alternatives,
    min_ade,
    min_fde,
    rollout_coverage,
    route_coverage,
    route_miss_causes,
    route_probabilities,
    route_weight_tv,
    true_distribution_nll,
)
from model.types import ModePrediction

Alternatives = dict[str, torch.Tensor]  # alt_xy (B, R, T, 2), alt_prob (B, R), alt_valid (B, R) [, ALT_REDRAWN]


def alternatives_tensors(alt: dict[str, np.ndarray]) -> Alternatives:
    """Cache arrays -> float64 tensors, with indistinguishable routes merged."""
    xy = torch.from_numpy(np.asarray(alt["alt_xy"], dtype=np.float64))
    prob = torch.from_numpy(np.asarray(alt["alt_prob"], dtype=np.float64))
    valid = torch.from_numpy(np.asarray(alt["alt_valid"], dtype=bool))
    prob, valid = merge_close_alternatives(xy, prob, valid)
    out = {"alt_xy": xy, "alt_prob": prob, "alt_valid": valid}
    if ALT_REDRAWN in alt:  # a merged route's rollouts drop out with it: the kept route's stand for both
        out[ALT_REDRAWN] = torch.from_numpy(np.asarray(alt[ALT_REDRAWN], dtype=np.float64))
    return out


class PerfectRoutePredictor:
    """The true alternatives as modes with their true weights (the reference ceiling)."""

    def __init__(self, sigma0_m: float = 0.2, growth_mps: float = 0.8, dt_s: float = 0.1) -> None:
        self.sigma0_m, self.growth_mps, self.dt_s = sigma0_m, growth_mps, dt_s

    def predict_with(self, batch: TrajectoryBatch, alt: Alternatives) -> ModePrediction:
        xy = torch.where(alt["alt_valid"][..., None, None], alt["alt_xy"], torch.full_like(alt["alt_xy"], math.inf))
        B, R, T, _ = xy.shape
        t = self.dt_s * torch.arange(1, T + 1, dtype=torch.float64)
        var = (self.sigma0_m + self.growth_mps * t) ** 2
        cov = (torch.eye(2, dtype=torch.float64) * var[:, None, None]).expand(B, R, T, 2, 2).contiguous()
        return ModePrediction(xy, torch.zeros(B, R, T, dtype=torch.float64), cov, alt["alt_prob"].clone(),
                              method="perfect_route_classifier")


class RedrawOraclePredictor(PerfectRoutePredictor):
    """Knows the route and the prior of the hidden behaviour, not its value: every route's N redrawn rollouts
    (ALT_REDRAWN, the car's IDM target speed and exponent drawn again from the spawn distribution) as modes,
    weighted p_r / N, with the perfect classifier's covariance. Scored against the one recorded rollout per route,
    its route recall bounds what N modes per route can reach without reading the hidden behaviour from the history
    (a predictor that does read it can do better)."""

    def predict_with(self, batch: TrajectoryBatch, alt: Alternatives) -> ModePrediction:
        if ALT_REDRAWN not in alt:
            raise ValueError("RedrawOraclePredictor needs redrawn rollouts (simulate --redraws N)")
        flat_xy, flat_p, flat_valid = flatten_rollouts(alt[ALT_REDRAWN], alt["alt_prob"], alt["alt_valid"])
        as_routes = {"alt_xy": flat_xy.double(), "alt_prob": flat_p, "alt_valid": flat_valid}
        return dataclasses.replace(super().predict_with(batch, as_routes), method="redraw_oracle")


# route recall split by the true route probability (renormalised over a sample's routes): [low, high) bands
ROUTE_PROB_BANDS = ((0.1, 0.3), (0.3, 0.6), (0.6, 1.01))


def band_label(low: float, high: float) -> str:
    return f"p in [{low:g}, {min(high, 1.0):g}{']' if high > 1.0 else ')'}"


def _per_sample(pred: ModePrediction, batch: TrajectoryBatch, alt: Alternatives) -> dict[str, np.ndarray]:
    xy, cov, prob = pred.xy.double(), pred.cov.double(), pred.prob.double()
    a_xy, a_p, a_v = alt["alt_xy"], alt["alt_prob"], alt["alt_valid"]
    covered, eligible = route_coverage(xy, a_xy, a_p, a_v)
    p = route_probabilities(a_p, a_v)  # as the metrics see them
    gt = batch.fut_xy.double()
    bands = {}
    for i, (low, high) in enumerate(ROUTE_PROB_BANDS):
        inside = (p >= low - 1e-9) & (p < high - 1e-9)
        bands[f"covered_band{i}"], bands[f"eligible_band{i}"] = (covered & inside).sum(-1), (eligible & inside).sum(-1)
    out = {"covered": covered.sum(-1), "eligible": eligible.sum(-1), **bands,
           "weight_tv": route_weight_tv(xy, prob, a_xy, a_p, a_v),
           "minADE": min_ade(xy, gt, batch.fut_mask), "minFDE": min_fde(xy, gt, batch.fut_mask),
           "alternatives": a_v.sum(-1), **_miss_terms(xy, alt)}
    for name, step in NLL_STEPS.items():
        out[f"true_nll_{name}"] = true_distribution_nll(xy, cov, prob, a_xy, a_p, a_v, step)
    if ALT_REDRAWN in alt:
        out.update(_rollout_terms(xy, cov, prob, alt))
    return {k: v.detach().cpu().double().numpy() for k, v in out.items()}


def _miss_terms(xy: torch.Tensor, alt: Alternatives) -> dict[str, torch.Tensor]:
    """Per sample, the missed routes by cause (model.metrics.route_miss_causes) and the summed |along-track| end
    error of the behind/ahead ones."""
    causes = route_miss_causes(xy, alt["alt_xy"], alt["alt_prob"], alt["alt_valid"])
    lengthwise = causes["behind"] | causes["ahead"]
    along = torch.where(lengthwise, causes["along_m"].abs(), torch.zeros_like(causes["along_m"]))
    return {**{f"miss_{c}": causes[c].sum(-1) for c in MISS_CAUSES}, "miss_along_abs_m": along.sum(-1)}


def _rollout_terms(xy: torch.Tensor, cov: torch.Tensor, prob: torch.Tensor, alt: Alternatives
                   ) -> dict[str, torch.Tensor]:
    """Per sample against the redrawn rollouts (each route's N futures with the hidden behaviour drawn again):
    covered route-equivalents (sum over routes of the share of rollouts reached) and the rollout NLL."""
    rollouts, a_p, a_v = alt[ALT_REDRAWN], alt["alt_prob"], alt["alt_valid"]
    covered, _ = rollout_coverage(xy, rollouts, a_p, a_v)
    flat = flatten_rollouts(rollouts, a_p, a_v)
    return {"covered_rollouts": covered.sum(-1),
            "true_nll_rollouts_3s": true_distribution_nll(xy, cov, prob, *flat, NLL_STEPS["3s"])}


def _summary(cols: dict[str, np.ndarray], sel: np.ndarray) -> dict[str, float]:
    if not sel.any():
        return {"count": 0}
    res = {"count": int(sel.sum()),
           "route_recall": float(cols["covered"][sel].sum() / max(cols["eligible"][sel].sum(), 1.0)),
           "weight_tv": float(cols["weight_tv"][sel].mean()),
           "true_nll": float(cols["true_nll_3s"][sel].mean())}
    for k in ("true_nll_1s", "true_nll_2s", "minADE", "minFDE"):
        res[k] = float(cols[k][sel].mean())
    if "covered_rollouts" in cols:  # against the redrawn rollouts (ALT_REDRAWN)
        res["rollout_recall"] = float(cols["covered_rollouts"][sel].sum() / max(cols["eligible"][sel].sum(), 1.0))
        res["true_nll_rollouts"] = float(cols["true_nll_rollouts_3s"][sel].mean())
    res["misses"] = _miss_summary(cols, sel)
    res["recall_by_route_prob"] = {}
    for i, (low, high) in enumerate(ROUTE_PROB_BANDS):
        routes = float(cols[f"eligible_band{i}"][sel].sum())
        recall = float(cols[f"covered_band{i}"][sel].sum() / routes) if routes else None
        res["recall_by_route_prob"][band_label(low, high)] = {"routes": int(routes), "route_recall": recall}
    return res


def _miss_summary(cols: dict[str, np.ndarray], sel: np.ndarray) -> dict[str, Any]:
    """The missed eligible routes by cause: counts, shares of the eligible routes, and the mean |along-track| end
    error of the lengthwise (behind/ahead) misses in metres."""
    eligible = int(cols["eligible"][sel].sum())
    counts = {c: int(cols[f"miss_{c}"][sel].sum()) for c in MISS_CAUSES}
    lengthwise = counts["behind"] + counts["ahead"]
    return {"eligible": eligible, "count": counts, "share": {c: n / max(eligible, 1) for c, n in counts.items()},
            "lengthwise_mean_along_m": float(cols["miss_along_abs_m"][sel].sum() / lengthwise) if lengthwise
            else None}


def evaluate_known_truth(predict: Callable[[TrajectoryBatch, Alternatives], ModePrediction], ds,
                         indices: np.ndarray, batch_size: int = 128) -> dict[str, Any]:
    """Known-truth metrics of `predict(batch, alternatives)` on `indices` of a cache split with alternatives:
    overall, over the multimodal samples and per scenario."""
    cols: dict[str, list[np.ndarray]] = {}
    scenarios: list[str] = []
    for start in range(0, len(indices), batch_size):
        rows = np.asarray(indices[start : start + batch_size])
        batch = ds.get_batch(rows)
        alt = alternatives_tensors(ds.get_alternatives(rows))
        for k, v in _per_sample(predict(batch, alt).to("cpu"), batch, alt).items():
            cols.setdefault(k, []).append(v)
        scenarios += [str(s) for s in batch.meta["scenario"]]
    data = {k: np.concatenate(v) for k, v in cols.items()}
    names = np.asarray(scenarios)
    everything = np.ones(len(names), bool)
    per_sample = {k: np.round(data[k], 5).tolist() for k in PER_SAMPLE if k in data}
    return {**_summary(data, everything), "multimodal": _summary(data, data["alternatives"] >= 2),
            "per_scenario": {s: _summary(data, names == s) for s in sorted(set(scenarios))},
            "per_sample": per_sample}


# kept per sample for paired comparisons of rows (the last two only against redrawn rollouts)
PER_SAMPLE = ("covered", "eligible", "weight_tv", "true_nll_3s", "covered_rollouts", "true_nll_rollouts_3s")
