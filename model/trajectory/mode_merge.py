"""Mode merging: modes whose positions lie within r metres of each other at every future step become one mode.

Why: a GMM row decodes one mode per latent component; for a standing target the M component modes lie centimetres
apart, so which of them is the min-ADE winner is noise and the top mode's hit rate is about 1/M whatever its weight
(benchmarks/results/calibration_fit.md: GMM-CUAE's top-mode ECE 0.23 on standing targets against 0.01-0.03 on
moving ones, under any one temperature). A planner then gets M copies of one future with its probability split.
Merging them is mixture reduction by moment matching (the weights sum; the mean trajectory is the weighted mean; the
covariance that of the merged mixture, sum_i w_i (S_i + (mu_i - mu)(mu_i - mu)^T) / W; the yaw the weighted circular
mean), which keeps the mixture's first two moments at every step.

The rule is greedy and deterministic: modes are taken in decreasing weight (stable); each one joins the first kept
mode (a leader) whose positions lie within r of its own at every step (the leader's own, unmerged trajectory), or
else becomes a leader. The output keeps the (B, M) layout: the leaders first in decreasing merged weight, then the
freed slots, each a copy of the merged mode its mode joined, with weight 0. So minADE / minFDE over the M slots are
those of the kept modes, the min-ADE winner (the first of equal ADEs) is always a kept mode, and the service drops the
zero-weight slots. r = 0 (`inference.merge_radius_m`, the default) returns the prediction unchanged.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from model.types import ModePrediction


def check_radius(radius_m: float) -> float:
    """radius_m as a float, or ValueError naming the config field (a bool, a non-number, negative or non-finite)."""
    if isinstance(radius_m, bool) or not isinstance(radius_m, int | float) or not math.isfinite(radius_m) \
            or radius_m < 0:
        raise ValueError(f"inference.merge_radius_m must be a finite number >= 0 (metres); got {radius_m!r}")
    return float(radius_m)


def _gather(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (B, M, ...) reordered along dim 1 by index (B, M')."""
    shape = index.shape + x.shape[2:]
    return x.gather(1, index.view(*index.shape, *([1] * (x.dim() - 2))).expand(shape))


def leaders(xy_sorted: torch.Tensor, radius_m: float) -> torch.Tensor:
    """(B, M) index of the leader each mode joins (itself for a leader), for modes in decreasing weight: xy (B, M, T,
    2). Mode j joins the first earlier leader whose positions lie within radius_m of its own at every step."""
    B, M = xy_sorted.shape[:2]
    gap_m = (xy_sorted[:, :, None] - xy_sorted[:, None]).norm(dim=-1).amax(-1)  # (B, M, M) worst step
    close = gap_m <= radius_m
    lead = torch.arange(M, device=xy_sorted.device).repeat(B, 1)
    is_leader = torch.ones(B, M, dtype=torch.bool, device=xy_sorted.device)
    for j in range(1, M):
        candidates = is_leader[:, :j] & close[:, :j, j]  # (B, j)
        joins = candidates.any(1)
        lead[:, j] = torch.where(joins, candidates.to(torch.int8).argmax(1), j)
        is_leader[:, j] = ~joins
    return lead


def _moments(xy: torch.Tensor, yaw: torch.Tensor, cov: torch.Tensor, prob: torch.Tensor, lead: torch.Tensor):
    """Per leader slot l: merged weight W (B, M), mean xy, circular-mean yaw, moment-matched cov (0 for non-leaders)."""
    M = prob.shape[1]
    member = torch.nn.functional.one_hot(lead, M).transpose(1, 2).to(prob.dtype)  # (B, L, M): mode j joins l
    weight = member * prob[:, None, :]
    merged_w = weight.sum(-1)  # (B, L)
    # a group whose weights are all 0 averages its members uniformly; an empty (non-leader) row divides by 1
    weight = torch.where(merged_w[..., None] > 0, weight, member)
    share = weight / weight.sum(-1, keepdim=True).clamp_min(1e-300)  # (B, L, M)
    mean = torch.einsum("blm,bmtc->bltc", share, xy)
    spread = xy[:, None] - mean[:, :, None]  # (B, L, M, T, 2)
    outer = spread[..., :, None] * spread[..., None, :]
    merged_cov = torch.einsum("blm,blmtcd->bltcd", share, cov[:, None] + outer)
    merged_yaw = torch.atan2(torch.einsum("blm,bmt->blt", share, yaw.sin()),
                             torch.einsum("blm,bmt->blt", share, yaw.cos()))
    return merged_w, mean, merged_yaw, merged_cov


def merge_close_modes(pred: ModePrediction, radius_m: float) -> ModePrediction:
    """`pred` with its modes within radius_m of each other at every step merged (the module's rule); 0: `pred`."""
    if check_radius(radius_m) == 0.0:
        return pred
    order = torch.argsort(-pred.prob, dim=1, stable=True)
    xy, yaw, cov, prob = (_gather(t, order).to(pred.xy.dtype) for t in (pred.xy, pred.yaw, pred.cov, pred.prob))
    lead = leaders(xy.to(torch.float64), radius_m)
    merged_w, mean, merged_yaw, merged_cov = _moments(xy, yaw, cov, prob, lead)
    is_leader = lead == torch.arange(lead.shape[1], device=lead.device)
    # leaders first in decreasing merged weight (stable), then the freed slots in their weight order
    slot = torch.argsort(-torch.where(is_leader, merged_w, torch.full_like(merged_w, -1.0)), dim=1, stable=True)
    source = lead.gather(1, slot)  # the merged mode each output slot shows
    out_prob = torch.where(is_leader.gather(1, slot), merged_w.gather(1, source), torch.zeros_like(merged_w))
    out_prob = out_prob.to(pred.prob.dtype)
    return dataclasses.replace(pred, xy=_gather(mean, source), yaw=_gather(merged_yaw, source),
                               cov=_gather(merged_cov, source), prob=out_prob)
