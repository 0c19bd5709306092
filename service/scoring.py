"""Reconstruction metrics against a given future: minADE, minFDE and the mixture NLL (pure numpy, per target).

Used by Reconstruct; all inputs are in one frame (the agent frame), per target:
xy (M, T, 2) m, cov (M, T, 2, 2) m^2, prob (M,), fut_xy (T, 2) m, fut_mask (T,) bool.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp


def displacement_errors(xy: np.ndarray, fut_xy: np.ndarray, fut_mask: np.ndarray) -> tuple[float, float]:
    """(minADE, minFDE) in metres over the valid future steps; NaN when no step is valid."""
    if not fut_mask.any():
        return float("nan"), float("nan")
    dist = np.linalg.norm(xy - fut_xy[None], axis=-1)  # (M, T)
    ade = dist[:, fut_mask].mean(axis=1)  # (M,)
    last = int(np.flatnonzero(fut_mask)[-1])
    return float(ade.min()), float(dist[:, last].min())


def mixture_nll(xy: np.ndarray, cov: np.ndarray, prob: np.ndarray, fut_xy: np.ndarray, fut_mask: np.ndarray) -> float:
    """-log sum_m p_m prod_t N(y_t; mu_mt, S_mt), divided by the number of valid steps (nats per step)."""
    n = int(fut_mask.sum())
    if n == 0:
        return float("nan")
    d = (fut_xy[None] - xy)[:, fut_mask]  # (M, n, 2)
    s = cov[:, fut_mask].astype(np.float64)  # (M, n, 2, 2)
    det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
    det = np.maximum(det, 1e-12)
    inv = np.stack([np.stack([s[..., 1, 1], -s[..., 0, 1]], -1), np.stack([-s[..., 1, 0], s[..., 0, 0]], -1)], -2)
    inv = inv / det[..., None, None]
    maha = np.einsum("mti,mtij,mtj->mt", d, inv, d)  # (M, n)
    ll = -0.5 * (maha + np.log(det) + 2.0 * np.log(2.0 * np.pi))  # (M, n)
    log_mix = logsumexp(np.log(np.maximum(prob, 1e-300)) + ll.sum(axis=1))
    return float(-log_mix / n)


def reconstruction_metrics(xy: np.ndarray, cov: np.ndarray, prob: np.ndarray, fut_xy: np.ndarray,
                           fut_mask: np.ndarray) -> dict[str, float]:
    ade, fde = displacement_errors(xy, fut_xy, fut_mask)
    return {"min_ade_m": ade, "min_fde_m": fde, "nll": mixture_nll(xy, cov, prob, fut_xy, fut_mask)}
