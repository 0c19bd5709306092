"""Trajectory metrics as pure functions: minADE/minFDE, INTERPRET miss rate, winner- and mixture-NLL.

Conventions (reference implementation section 5, data.md):
- pred (B, M, T, 2) and gt (B, T, 2) in metres, same frame. Modes with any non-finite coordinate (the authors mark
  empty clusters with +inf) drop out of every min and get zero weight in the mixture.
- ADE = mean over the valid steps of the L2 error; FDE = L2 error at the last valid step; min over modes.
- Miss (INTERPRET): a mode misses if, in the frame aligned with the ground-truth yaw at the last step,
  |lateral error| > 1 m or |longitudinal error| > thr(v); thr = 1 (v < 1.4 m/s), 1 + (v - 1.4)/(11 - 1.4)
  (1.4 <= v <= 11), 2 (v > 11), v = ground-truth speed at the last step. A case misses if all its modes miss.
  "Last step" is the last VALID future step (`last_valid_state`): its yaw, and its speed from the displacement since
  the previous valid position (the origin, the agent's position at t0, counts as valid), never index -1 when masked.
- NLL at 1 s / 2 s / 3 s: step indices 9 / 19 / 29, 2-D Gaussian with the per-step 2x2 covariance.
  winner_nll: NLL of one winner mode; default winner = the min-ADE mode (one winner for all horizons);
    `winner="min_dist"` picks the closest mode at that step, `winner="min_nll"` the authors' min over modes of the NLL.
  mixture_nll: the true mixture NLL -log sum_m p_m N(gt_t; mu_m,t, Sigma_m,t) (log-sum-exp).
  mixture_nll_weighted_average: the authors' sum_m p_m NLL_m (their CXP "mixture NLL"), kept as an option.
Mode-weight calibration (the weights a planner reads as probabilities): a mode's probability is read as the
probability that it is the WINNER, the min-ADE mode (one winner per case, so the weights are a categorical forecast
over M classes and sum to 1 like the outcome does; the same winner as the winner-NLL). `top_mode_terms`: the top
mode's probability, whether the top mode is the winner ("hit") and the multi-class Brier score sum_m (p_m - 1[m is
the winner])^2. `top_mode_ece`: sum over 10 equal-width bins of p_top of (bin share) |mean p_top - hit rate|.
Uniform weights (every mode 1/M, or M = 1) carry no probability: callers report these metrics as n/a (None).
Masks are optional: `mask` (B, T) bool marks valid ground-truth steps (all valid when None).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from model.distributions import gaussian_nll_2d

NLL_STEPS = {"1s": 9, "2s": 19, "3s": 29}
MISS_LATERAL_M = 1.0


def _check(pred: torch.Tensor, gt: torch.Tensor) -> None:
    if pred.dim() != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be (B, M, T, 2); got {tuple(pred.shape)}")
    if gt.shape != (pred.shape[0], pred.shape[2], 2):
        raise ValueError(f"gt must be (B, T, 2) = {(pred.shape[0], pred.shape[2], 2)}; got {tuple(gt.shape)}")


def _valid_modes(pred: torch.Tensor) -> torch.Tensor:
    """(B, M) True where the mode's trajectory is finite everywhere."""
    return torch.isfinite(pred).flatten(2).all(-1)


def _last_valid_index(mask: torch.Tensor | None, B: int, T: int, device: torch.device) -> torch.Tensor:
    if mask is None:
        return torch.full((B,), T - 1, dtype=torch.long, device=device)
    steps = torch.arange(T, device=device).expand(B, T)
    return torch.where(mask, steps, torch.full_like(steps, -1)).max(-1).values.clamp_min(0)


def last_valid_state(
    gt: torch.Tensor, gt_yaw: torch.Tensor, mask: torch.Tensor | None, dt_s: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ground-truth yaw (B,) rad and speed (B,) m/s at the last valid future step (for the miss thresholds).

    gt (B, T, 2) m with the origin at the agent's position at t0, gt_yaw (B, T), mask (B, T) or None (all valid).
    Speed = |xy[last] - xy[prev]| / (dt_s * (last - prev)), prev = the previous valid step (or the origin, t0).
    """
    B, T, _ = gt.shape
    if gt_yaw.shape != (B, T):
        raise ValueError(f"gt_yaw must be (B, T) = {(B, T)}; got {tuple(gt_yaw.shape)}")
    if dt_s <= 0:
        raise ValueError(f"dt_s must be > 0; got {dt_s}")
    valid = torch.ones(B, T, dtype=torch.bool, device=gt.device) if mask is None else mask.to(torch.bool)
    last = _last_valid_index(valid, B, T, gt.device)  # (B,)
    steps = torch.arange(T, device=gt.device).expand(B, T)
    before = valid & (steps < last[:, None])
    prev = torch.where(before, steps, torch.full_like(steps, -1)).max(-1).values  # -1 = the origin
    xy_ext = torch.cat([torch.zeros_like(gt[:, :1]), gt], 1)  # index i + 1 = future step i
    p_last = xy_ext.gather(1, (last + 1).view(B, 1, 1).expand(B, 1, 2))[:, 0]
    p_prev = xy_ext.gather(1, (prev + 1).view(B, 1, 1).expand(B, 1, 2))[:, 0]
    gap = (last - prev).clamp_min(1).to(gt.dtype)
    speed = torch.linalg.vector_norm(p_last - p_prev, dim=-1) / (dt_s * gap)
    yaw = gt_yaw.gather(1, last[:, None])[:, 0]
    return yaw, speed


def displacement(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """(B, M, T) L2 error per mode and step, inf for non-finite modes."""
    _check(pred, gt)
    err = torch.linalg.vector_norm(pred - gt.unsqueeze(1), dim=-1)
    return torch.where(torch.isfinite(err), err, torch.full_like(err, math.inf))


def ade(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B, M) average displacement error over the valid steps (inf for non-finite modes)."""
    d = displacement(pred, gt)  # (B, M, T)
    if mask is None:
        return d.mean(-1)
    m = mask.unsqueeze(1).to(d.dtype)
    d = torch.where(mask.unsqueeze(1), d, torch.zeros_like(d))
    return d.sum(-1) / m.sum(-1).clamp_min(1.0)


def fde(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B, M) final displacement error at the last valid step."""
    d = displacement(pred, gt)
    last = _last_valid_index(mask, d.shape[0], d.shape[2], d.device)
    return d.gather(2, last.view(-1, 1, 1).expand(-1, d.shape[1], 1)).squeeze(-1)


def min_ade(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) minimum over modes of ADE."""
    return ade(pred, gt, mask).min(-1).values


def min_fde(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) minimum over modes of FDE."""
    return fde(pred, gt, mask).min(-1).values


def miss_threshold_lon_m(speed_mps: torch.Tensor) -> torch.Tensor:
    """INTERPRET longitudinal threshold thr(v) in metres for the ground-truth speed at the last step."""
    v = speed_mps.abs()
    ramp = 1.0 + (v - 1.4) / (11.0 - 1.4)
    return torch.where(v < 1.4, torch.ones_like(v), torch.where(v > 11.0, torch.full_like(v, 2.0), ramp))


def miss(
    pred: torch.Tensor,
    gt: torch.Tensor,
    gt_yaw_last: torch.Tensor,
    gt_speed_last: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B,) bool: True where every mode misses (INTERPRET definition, module docstring).

    Args:
        gt_yaw_last: (B,) ground-truth yaw at the last step, rad, in the frame of pred/gt.
        gt_speed_last: (B,) ground-truth speed at the last step, m/s.
    """
    _check(pred, gt)
    B, M, T, _ = pred.shape
    last = _last_valid_index(mask, B, T, pred.device)
    p_last = pred.gather(2, last.view(-1, 1, 1, 1).expand(-1, M, 1, 2)).squeeze(2)  # (B, M, 2)
    g_last = gt.gather(1, last.view(-1, 1, 1).expand(-1, 1, 2)).squeeze(1)  # (B, 2)
    err = p_last - g_last.unsqueeze(1)
    c, s = torch.cos(gt_yaw_last).unsqueeze(1), torch.sin(gt_yaw_last).unsqueeze(1)
    lon = err[..., 0] * c + err[..., 1] * s
    lat = -err[..., 0] * s + err[..., 1] * c
    thr = miss_threshold_lon_m(gt_speed_last).unsqueeze(1)
    mode_hit = (lat.abs() <= MISS_LATERAL_M) & (lon.abs() <= thr) & _valid_modes(pred)
    return ~mode_hit.any(-1)


def step_nll(pred: torch.Tensor, cov: torch.Tensor, gt: torch.Tensor, step_idx: int) -> torch.Tensor:
    """(B, M) per-mode 2-D Gaussian NLL of gt at `step_idx` (inf for non-finite modes)."""
    _check(pred, gt)
    if cov.shape != (*pred.shape, 2):
        raise ValueError(f"cov must be (B, M, T, 2, 2) = {(*pred.shape, 2)}; got {tuple(cov.shape)}")
    T = pred.shape[2]
    if not -T <= step_idx < T:
        raise ValueError(f"step_idx {step_idx} out of range for T={T}")
    valid = _valid_modes(pred)
    err = pred[:, :, step_idx] - gt[:, step_idx].unsqueeze(1)  # (B, M, 2)
    c = cov[:, :, step_idx]
    eye = torch.eye(2, dtype=c.dtype, device=c.device)
    err = torch.where(valid.unsqueeze(-1), err, torch.zeros_like(err))
    c = torch.where(valid.view(*valid.shape, 1, 1), c, eye.expand_as(c))
    nll = gaussian_nll_2d(err, c)
    return torch.where(valid, nll, torch.full_like(nll, math.inf))


def winner_nll(
    pred: torch.Tensor,
    cov: torch.Tensor,
    gt: torch.Tensor,
    step_idx: int,
    winner: str = "min_ade",
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """(B,) NLL at `step_idx` of the winner mode: "min_ade" (default), "min_dist" (at the step) or "min_nll"."""
    nll = step_nll(pred, cov, gt, step_idx)  # (B, M)
    if winner == "min_nll":
        return nll.min(-1).values
    if winner == "min_ade":
        idx = ade(pred, gt, mask).argmin(-1)
    elif winner == "min_dist":
        idx = displacement(pred, gt)[:, :, step_idx].argmin(-1)
    else:
        raise ValueError(f"winner must be 'min_ade', 'min_dist' or 'min_nll'; got {winner!r}")
    return nll.gather(1, idx.unsqueeze(1)).squeeze(1)


def _log_prob(prob: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    if prob.shape != pred.shape[:2]:
        raise ValueError(f"prob must be (B, M) = {tuple(pred.shape[:2])}; got {tuple(prob.shape)}")
    p = torch.where(_valid_modes(pred), prob.clamp_min(0.0), torch.zeros_like(prob))
    total = p.sum(-1, keepdim=True)
    if bool((total <= 0).any()):
        raise ValueError("prob: some row has no positive weight on a finite mode")
    return torch.log(p / total)


def mixture_nll(
    pred: torch.Tensor, cov: torch.Tensor, prob: torch.Tensor, gt: torch.Tensor, step_idx: int
) -> torch.Tensor:
    """(B,) true mixture NLL -log sum_m p_m N(gt_t; mu_m,t, Sigma_m,t) at `step_idx` (prob renormalised)."""
    nll = step_nll(pred, cov, gt, step_idx)
    return -torch.logsumexp(_log_prob(prob, pred) - nll, dim=-1)


def mixture_nll_weighted_average(
    pred: torch.Tensor, cov: torch.Tensor, prob: torch.Tensor, gt: torch.Tensor, step_idx: int
) -> torch.Tensor:
    """(B,) the authors' CXP "mixture NLL": sum_m p_m NLL_m (an upper bound of `mixture_nll`)."""
    nll = step_nll(pred, cov, gt, step_idx)
    w = _log_prob(prob, pred).exp()
    return torch.where(w > 0, w * nll, torch.zeros_like(nll)).sum(-1)


def mode_winner(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) index of the winner mode: the min-ADE mode (module docstring)."""
    return ade(pred, gt, mask).argmin(-1)


def uniform_weights(prob: torch.Tensor, atol: float = 1e-6) -> torch.Tensor:
    """(B,) True where a row's weights are all equal (they say nothing about which mode wins; M = 1 included)."""
    return (prob.amax(-1) - prob.amin(-1)) <= atol * prob.sum(-1).abs().clamp_min(1e-30)


def top_mode_terms(
    pred: torch.Tensor, prob: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """Per-sample (B,) top-mode probability, top-mode hit (1.0 if the most probable mode is the winner; ties go to
    the lowest index), Brier score and the uniform-weights flag. prob (B, M) is renormalised over finite modes."""
    p = _log_prob(prob, pred).exp()
    return {**top_mode_scores(p, mode_winner(pred, gt, mask)), "uniform": uniform_weights(prob).to(p.dtype)}


def top_mode_scores(p: torch.Tensor, winner: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-sample (B,) top-mode probability, top-mode hit and Brier score of normalised weights p (B, M) against
    the winner indices (B,) (ties of p go to the lowest index)."""
    onehot = torch.nn.functional.one_hot(winner, p.shape[1]).to(p.dtype)
    top = p.argmax(-1)
    return {"top_prob": p.gather(1, top[:, None])[:, 0], "top_hit": (top == winner).to(p.dtype),
            "brier": ((p - onehot) ** 2).sum(-1)}


def calibration_bins(p: np.ndarray, hit: np.ndarray, bins: int = 10) -> dict[str, list]:
    """Equal-width bins of p in [0, 1]: edges, count, mean p and hit rate per bin (None for empty bins)."""
    if bins < 1:
        raise ValueError(f"bins must be >= 1; got {bins}")
    p, hit = np.asarray(p, dtype=np.float64), np.asarray(hit, dtype=np.float64)
    if p.shape != hit.shape:
        raise ValueError(f"p and hit must have one shape; got {p.shape} and {hit.shape}")
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(p, edges[1:-1]), 0, bins - 1)
    count, mean_p, rate = [], [], []
    for b in range(bins):
        sel = which == b
        count.append(int(sel.sum()))
        mean_p.append(float(p[sel].mean()) if sel.any() else None)
        rate.append(float(hit[sel].mean()) if sel.any() else None)
    return {"edges": [float(e) for e in edges], "count": count, "mean_p": mean_p, "hit_rate": rate}


def top_mode_ece(p: np.ndarray, hit: np.ndarray, bins: int = 10) -> float | None:
    """Expected calibration error of the top mode: sum over bins of (share) |mean p - hit rate|; None if empty."""
    b = calibration_bins(p, hit, bins)
    n = sum(b["count"])
    if n == 0:
        return None
    return float(sum(c / n * abs(m - r) for c, m, r in zip(b["count"], b["mean_p"], b["hit_rate"], strict=True) if c))


def trajectory_metrics(
    pred: torch.Tensor,
    cov: torch.Tensor,
    prob: torch.Tensor,
    gt: torch.Tensor,
    gt_yaw_last: torch.Tensor,
    gt_speed_last: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Every per-sample metric (B,): minADE, minFDE, miss (float 0/1), nll_mix_{1,2,3}s, nll_win_{1,2,3}s."""
    out = {
        "minADE": min_ade(pred, gt, mask),
        "minFDE": min_fde(pred, gt, mask),
        "miss": miss(pred, gt, gt_yaw_last, gt_speed_last, mask).to(pred.dtype),
    }
    for name, idx in NLL_STEPS.items():
        if idx >= pred.shape[2]:
            continue
        out[f"nll_mix_{name}"] = mixture_nll(pred, cov, prob, gt, idx)
        out[f"nll_win_{name}"] = winner_nll(pred, cov, gt, idx, mask=mask)
    return out


def path_mixture_nll(
    pred: torch.Tensor, cov: torch.Tensor, prob: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """(B,) NLL of the whole ground-truth path under the mode mixture, in nats per valid step.

    -log sum_m p_m prod_t N(gt_t; mu_m,t, Sigma_m,t) over the valid steps t (mask; all when None), divided by their
    number (NaN where no step is valid). The service's Reconstruct reports it next to minADE / minFDE.
    """
    _check(pred, gt)
    nll = gaussian_nll_2d(pred - gt.unsqueeze(1), cov)  # (B, M, T)
    valid = torch.ones(nll.shape[0], nll.shape[2], dtype=torch.bool, device=nll.device) if mask is None else mask
    path = torch.where(valid.unsqueeze(1), nll, torch.zeros_like(nll)).sum(-1)  # (B, M)
    n = valid.sum(-1).to(nll.dtype)
    out = -torch.logsumexp(_log_prob(prob, pred) - path, dim=-1) / n
    return torch.where(n > 0, out, torch.full_like(out, math.nan))


# ----------------------------------------------------------------------------------------------------------------
# Known-truth metrics (simulated junctions, model.data.simulate): every sample carries its true alternatives
# {(route r, p_r, y_r)}: alt_xy (B, R, T, 2) m in the frame of pred, alt_prob (B, R), alt_valid (B, R) bool
# (padded routes False; alt_prob is renormalised over the valid routes).
# ----------------------------------------------------------------------------------------------------------------

ROUTE_MIN_PROB = 0.1  # routes below this probability are not required for the recall
ROUTE_HIT_FDE_M = 2.0  # a mode covers a route when its FDE to y_r is at most this


def _check_alternatives(pred: torch.Tensor, alt_xy: torch.Tensor, alt_prob: torch.Tensor,
                        alt_valid: torch.Tensor) -> torch.Tensor:
    """Validate shapes; return alt_prob renormalised over the valid routes (B, R)."""
    B, _, T, _ = pred.shape
    R = alt_xy.shape[1] if alt_xy.dim() == 4 else -1
    if alt_xy.shape != (B, R, T, 2):
        raise ValueError(f"alt_xy must be (B, R, T, 2) with B={B}, T={T}; got {tuple(alt_xy.shape)}")
    if alt_prob.shape != (B, R) or alt_valid.shape != (B, R):
        raise ValueError(f"alt_prob and alt_valid must be (B, R) = {(B, R)}; got {tuple(alt_prob.shape)}, "
                         f"{tuple(alt_valid.shape)}")
    if not bool(alt_valid.any(-1).all()):
        raise ValueError("alt_valid: some sample has no valid alternative")
    return route_probabilities(alt_prob, alt_valid, pred.dtype)


def route_probabilities(alt_prob: torch.Tensor, alt_valid: torch.Tensor, dtype: torch.dtype = torch.float64
                        ) -> torch.Tensor:
    """(B, R) true route probabilities renormalised over each sample's valid routes (0 on invalid ones)."""
    p = torch.where(alt_valid, alt_prob.to(dtype).clamp_min(0.0), torch.zeros_like(alt_prob, dtype=dtype))
    total = p.sum(-1, keepdim=True)
    if bool((total <= 0).any()):
        raise ValueError("alt_prob: some sample has no positive probability on a valid alternative")
    return p / total


def merge_close_alternatives(alt_xy: torch.Tensor, alt_prob: torch.Tensor, alt_valid: torch.Tensor,
                             tol_m: float = ROUTE_HIT_FDE_M) -> tuple[torch.Tensor, torch.Tensor]:
    """Routes whose futures end within `tol_m` of each other are one outcome over the horizon (e.g. straight and
    left while the car is still far from the junction): greedily, in order of probability, each route joins the
    first more likely kept route whose final point is within `tol_m`, adding its probability.

    Returns (alt_prob (B, R), alt_valid (B, R)) with merged routes invalid and their mass on the kept route.
    """
    prob = torch.where(alt_valid, alt_prob, torch.zeros_like(alt_prob)).clone()
    valid = alt_valid.clone()
    end = alt_xy[:, :, -1]  # (B, R, 2)
    for b in range(alt_xy.shape[0]):
        order = [int(r) for r in torch.argsort(-prob[b], stable=True) if bool(alt_valid[b, r])]
        kept: list[int] = []
        for r in order:
            near = [k for k in kept if float(torch.linalg.vector_norm(end[b, r] - end[b, k])) <= tol_m]
            if near:
                prob[b, near[0]] += prob[b, r]
                prob[b, r] = 0.0
                valid[b, r] = False
            else:
                kept.append(r)
    return prob, valid


def _mode_route_distance(pred: torch.Tensor, alt_xy: torch.Tensor, alt_valid: torch.Tensor) -> torch.Tensor:
    """(B, M, R, T) L2 distance of every mode to every alternative per step (inf for invalid routes or modes)."""
    d = torch.linalg.vector_norm(pred.unsqueeze(2) - alt_xy.unsqueeze(1).to(pred.dtype), dim=-1)
    ok = _valid_modes(pred)[:, :, None, None] & alt_valid[:, None, :, None] & torch.isfinite(d)
    return torch.where(ok, d, torch.full_like(d, math.inf))


def route_coverage(pred: torch.Tensor, alt_xy: torch.Tensor, alt_prob: torch.Tensor, alt_valid: torch.Tensor,
                   min_prob: float = ROUTE_MIN_PROB, fde_m: float = ROUTE_HIT_FDE_M
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """(covered, eligible), both (B, R) bool: eligible routes have p_r >= min_prob; covered ones also have a mode
    whose FDE to y_r is <= fde_m."""
    p = _check_alternatives(pred, alt_xy, alt_prob, alt_valid)
    return _covered(_mode_route_distance(pred, alt_xy, alt_valid)[..., -1], p, alt_valid, min_prob, fde_m)


def _covered(fde_mr: torch.Tensor, p: torch.Tensor, alt_valid: torch.Tensor, min_prob: float, fde_m: float
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """(covered, eligible) (B, R) from the modes' FDE to every route fde_mr (B, M, R) and the route probabilities."""
    eligible = alt_valid & (p >= min_prob - 1e-9)
    return eligible & (fde_mr.min(1).values <= fde_m), eligible


def route_recall(pred: torch.Tensor, alt_xy: torch.Tensor, alt_prob: torch.Tensor, alt_valid: torch.Tensor,
                 min_prob: float = ROUTE_MIN_PROB, fde_m: float = ROUTE_HIT_FDE_M) -> torch.Tensor:
    """Scalar: the share of true routes with p_r >= min_prob (over all samples) that some mode covers."""
    covered, eligible = route_coverage(pred, alt_xy, alt_prob, alt_valid, min_prob, fde_m)
    return covered.sum().to(pred.dtype) / eligible.sum().clamp_min(1).to(pred.dtype)


def mode_route(pred: torch.Tensor, alt_xy: torch.Tensor, alt_valid: torch.Tensor) -> torch.Tensor:
    """(B, M) index of the route each mode belongs to: the alternative nearest by ADE."""
    return _nearest_by_ade(_mode_route_distance(pred, alt_xy, alt_valid))


def _nearest_by_ade(dist: torch.Tensor) -> torch.Tensor:
    """(B, M) nearest route by ADE from the mode-route distances dist (B, M, R, T)."""
    return dist.mean(-1).argmin(-1)


def route_weights(pred: torch.Tensor, prob: torch.Tensor, alt_xy: torch.Tensor, alt_valid: torch.Tensor
                  ) -> torch.Tensor:
    """(B, R) predicted probability per route: the mode weights (renormalised over finite modes) summed per route."""
    w = _log_prob(prob, pred).exp()  # (B, M)
    q = torch.zeros(alt_valid.shape, dtype=w.dtype, device=w.device)
    return q.scatter_add(1, mode_route(pred, alt_xy, alt_valid), w)


def route_weight_tv(pred: torch.Tensor, prob: torch.Tensor, alt_xy: torch.Tensor, alt_prob: torch.Tensor,
                    alt_valid: torch.Tensor) -> torch.Tensor:
    """(B,) total variation 0.5 sum_r |p_r - q_r| between the true route probabilities and the predicted ones."""
    p = _check_alternatives(pred, alt_xy, alt_prob, alt_valid)
    return 0.5 * (p - route_weights(pred, prob, alt_xy, alt_valid)).abs().sum(-1)


def true_distribution_nll(pred: torch.Tensor, cov: torch.Tensor, prob: torch.Tensor, alt_xy: torch.Tensor,
                          alt_prob: torch.Tensor, alt_valid: torch.Tensor, step_idx: int) -> torch.Tensor:
    """(B,) sum_r p_r * mixture_nll(y_r) at `step_idx`: the expected NLL of the true future distribution under the
    predicted mixture (the cross-entropy of a distribution of point outcomes)."""
    p = _check_alternatives(pred, alt_xy, alt_prob, alt_valid)
    out = torch.zeros(pred.shape[0], dtype=pred.dtype, device=pred.device)
    for r in range(alt_xy.shape[1]):
        nll = mixture_nll(pred, cov, prob, alt_xy[:, r].to(pred.dtype), step_idx)
        out = out + torch.where(p[:, r] > 0, p[:, r] * nll, torch.zeros_like(nll))
    return out


def flatten_rollouts(rollouts_xy: torch.Tensor, alt_prob: torch.Tensor, alt_valid: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Several rollouts per route as alternatives of their own: rollouts_xy (B, R, N, T, 2) -> alt_xy (B, R*N, T, 2),
    alt_prob (B, R*N) = p_r / N (p_r renormalised over the valid routes), alt_valid (B, R*N)."""
    B, R, N, T, _ = rollouts_xy.shape
    if alt_prob.shape != (B, R) or alt_valid.shape != (B, R):
        raise ValueError(f"alt_prob and alt_valid must be (B, R) = {(B, R)}; got {tuple(alt_prob.shape)}, "
                         f"{tuple(alt_valid.shape)}")
    p = route_probabilities(alt_prob, alt_valid, rollouts_xy.dtype) / N
    return (rollouts_xy.reshape(B, R * N, T, 2), p.repeat_interleave(N, dim=1),
            alt_valid.repeat_interleave(N, dim=1))


def rollout_coverage(pred: torch.Tensor, rollouts_xy: torch.Tensor, alt_prob: torch.Tensor, alt_valid: torch.Tensor,
                     min_prob: float = ROUTE_MIN_PROB, fde_m: float = ROUTE_HIT_FDE_M
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Route recall against several rollouts per route (rollouts_xy (B, R, N, T, 2), e.g. the car's hidden behaviour
    drawn again): (covered (B, R) float, the share of route r's N rollouts that some mode reaches within fde_m at
    the last step, 0 where not eligible; eligible (B, R) bool, as in `route_coverage`). With N = 1 it is
    `route_coverage` (as floats)."""
    B, R, N, T, _ = rollouts_xy.shape
    p = _check_alternatives(pred, rollouts_xy[:, :, 0], alt_prob, alt_valid)
    eligible = alt_valid & (p >= min_prob - 1e-9)
    flat_xy, flat_valid = rollouts_xy.reshape(B, R * N, T, 2), alt_valid.repeat_interleave(N, dim=1)
    fde_mr = _mode_route_distance(pred, flat_xy, flat_valid)[..., -1].min(1).values  # (B, R*N)
    hit = (fde_mr <= fde_m).reshape(B, R, N).to(pred.dtype).mean(-1)
    return torch.where(eligible, hit, torch.zeros_like(hit)), eligible


# why an eligible route is missed: no mode belongs to it (mode_route), or its own modes end too far from y_r; the
# nearest of them splits into an along-track error (signed, negative = behind y_r's end: too slow) and a cross-track
# one, in the frame of y_r's direction over its last step
MISS_CAUSES = ("off_route", "behind", "ahead", "lateral")


def _end_direction(alt_xy: torch.Tensor) -> torch.Tensor:
    """(B, R, 2) unit direction of each alternative at its end: its last step, else (a car at rest) its whole
    displacement, else the x axis."""
    last = alt_xy[..., -1, :] - alt_xy[..., -2, :]
    whole = alt_xy[..., -1, :] - alt_xy[..., 0, :]
    d = torch.where((torch.linalg.vector_norm(last, dim=-1) > 1e-6)[..., None], last, whole)
    norm = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    x_axis = torch.zeros_like(d)
    x_axis[..., 0] = 1.0
    return torch.where(norm > 1e-6, d / norm.clamp_min(1e-12), x_axis)


def route_miss_causes(pred: torch.Tensor, alt_xy: torch.Tensor, alt_prob: torch.Tensor, alt_valid: torch.Tensor,
                      min_prob: float = ROUTE_MIN_PROB, fde_m: float = ROUTE_HIT_FDE_M) -> dict[str, torch.Tensor]:
    """Per eligible route that no mode covers (route_coverage), one cause, each a (B, R) bool (they partition the
    misses): "off_route" (no mode belongs to r by ADE), else the end error of r's nearest own mode is mostly
    along-track, "behind" (too slow) or "ahead" (too fast), or mostly cross-track, "lateral". Also "along_m" and
    "cross_m" (B, R): that mode's signed along-track and absolute cross-track end errors (NaN where not such a miss)."""
    p = _check_alternatives(pred, alt_xy, alt_prob, alt_valid)
    dist = _mode_route_distance(pred, alt_xy, alt_valid)  # (B, M, R, T), once for the coverage and the ownership
    fde = dist[..., -1]  # (B, M, R)
    covered, eligible = _covered(fde, p, alt_valid, min_prob, fde_m)
    missed = eligible & ~covered
    R = alt_xy.shape[1]
    own = (_nearest_by_ade(dist)[..., None] == torch.arange(R, device=pred.device)) \
        & _valid_modes(pred)[..., None]  # (B, M, R): mode m belongs to route r (mode_route)
    nearest = torch.where(own, fde, torch.full_like(fde, math.inf)).argmin(1)  # (B, R)
    end = torch.gather(pred[:, :, -1], 1, nearest[..., None].expand(*nearest.shape, 2))  # (B, R, 2)
    err = end - alt_xy[:, :, -1].to(pred.dtype)
    u = _end_direction(alt_xy.to(pred.dtype))
    along = (err * u).sum(-1)
    cross = (err[..., 0] * u[..., 1] - err[..., 1] * u[..., 0]).abs()
    on_route = missed & own.any(1)
    nan = torch.full_like(along, math.nan)
    lengthwise = along.abs() >= cross
    return {"off_route": missed & ~own.any(1), "behind": on_route & lengthwise & (along < 0),
            "ahead": on_route & lengthwise & (along >= 0), "lateral": on_route & ~lengthwise,
            "along_m": torch.where(on_route, along, nan), "cross_m": torch.where(on_route, cross, nan)}
