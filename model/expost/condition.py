"""Conditioning of a fitted joint (CXP) mixture on the prior block, and the choice of the conditioning point.

    mu_1|2   = mu_1 + S_12 S_22^-1 (z_2 - mu_2)
    S_1|2    = S_11 - S_12 S_22^-1 S_21
    w_c|z_2  = w_c N(z_2; mu_2, S_22) / sum_c' w_c' N(z_2; mu_2', S_22')
computed with Cholesky solves and log-space weights. The prior sigma point to condition on is the one of highest
marginal density p(z_2) (paper, `mode="max"`); the authors' code takes the lowest (`mode="min"`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from model.distributions import LOG_2PI, GaussianMixture
from model.expost.fit import FittedGMM, _safe_cholesky


def _cond_index(D: int, Dc: int, cond_dims: str | Sequence[int]) -> tuple[torch.Tensor, torch.Tensor]:
    if isinstance(cond_dims, str):
        if cond_dims == "last":
            cond = torch.arange(D - Dc, D)
        elif cond_dims == "first":
            cond = torch.arange(Dc)
        else:
            raise ValueError(f"cond_dims must be 'last', 'first' or a list of dims; got {cond_dims!r}")
    else:
        cond = torch.as_tensor(list(cond_dims), dtype=torch.long)
        if cond.numel() != Dc or len(set(cond.tolist())) != Dc or not bool(((cond >= 0) & (cond < D)).all()):
            raise ValueError(f"cond_dims must list {Dc} distinct dims in [0, {D}); got {list(cond_dims)}")
    mask = torch.ones(D, dtype=torch.bool)
    mask[cond] = False
    return torch.arange(D)[mask], cond


def marginal_mixture(gmm: FittedGMM, dims: torch.Tensor) -> GaussianMixture:
    """The mixture of the marginal over `dims` (same weights, sub-blocks of means and covariances)."""
    dims = dims.to(gmm.means.device)
    cov = gmm.covs[:, dims][:, :, dims]
    return GaussianMixture(gmm.weights.log(), gmm.means[:, dims], _safe_cholesky(cov))


def condition_gmm(gmm: FittedGMM, cond: torch.Tensor, cond_dims: str | Sequence[int] = "last") -> GaussianMixture:
    """Condition the joint mixture on values of the `cond_dims` block (module docstring for the formulas).

    Args:
        gmm: joint mixture over D dims.
        cond: (B, Dc) values of the conditioning block (the prior latent).
        cond_dims: "last" (authors: [z_post ; z_prior]), "first", or explicit dims.
    Returns:
        GaussianMixture over the other D - Dc dims, batch (B,): log_weights (B, C), means (B, C, D1),
        scale_tril (B, C, D1, D1), float64.
    """
    if cond.dim() != 2:
        raise ValueError(f"cond must be (B, Dc); got {tuple(cond.shape)}")
    D, Dc = gmm.dim, cond.shape[1]
    if not 0 < Dc < D:
        raise ValueError(f"cond has {Dc} dims; the mixture has {D} (need 0 < Dc < D)")
    keep, cdims = _cond_index(D, Dc, cond_dims)
    dev = gmm.means.device
    keep, cdims = keep.to(dev), cdims.to(dev)
    S = gmm.covs
    S11 = S[:, keep][:, :, keep]
    S12 = S[:, keep][:, :, cdims]
    S22 = S[:, cdims][:, :, cdims]
    mu1, mu2 = gmm.means[:, keep], gmm.means[:, cdims]
    L22 = _safe_cholesky(S22)  # (C, Dc, Dc)
    gain_t = torch.cholesky_solve(S12.transpose(-1, -2), L22)  # (C, Dc, D1) = S22^-1 S21
    diff = cond.to(dev, torch.float64).unsqueeze(1) - mu2  # (B, C, Dc)
    means = mu1 + torch.einsum("cij,bci->bcj", gain_t, diff)  # (B, C, D1)
    cov = S11 - S12 @ gain_t  # (C, D1, D1)
    L1 = _safe_cholesky(cov)
    y = torch.linalg.solve_triangular(L22.expand(diff.shape[0], -1, -1, -1), diff.unsqueeze(-1), upper=False)
    log_det22 = torch.log(torch.diagonal(L22, dim1=-2, dim2=-1)).sum(-1)  # (C,)
    log_marg = -0.5 * y.squeeze(-1).pow(2).sum(-1) - log_det22 - 0.5 * Dc * LOG_2PI  # (B, C)
    log_w = gmm.weights.log() + log_marg
    B = cond.shape[0]
    return GaussianMixture(log_w, means, L1.expand(B, *L1.shape))


def select_condition_point(
    gmm: FittedGMM, points: torch.Tensor, mode: str = "max", cond_dims: str | Sequence[int] = "last"
) -> torch.Tensor:
    """The candidate (B, Dc) of points (B, K, Dc) with the highest ("max", paper) or lowest ("min", authors')
    marginal density p(z_2) under the joint mixture's conditioning block."""
    if points.dim() != 3:
        raise ValueError(f"points must be (B, K, Dc); got {tuple(points.shape)}")
    if mode not in ("max", "min"):
        raise ValueError(f"mode must be 'max' or 'min'; got {mode!r}")
    _, cdims = _cond_index(gmm.dim, points.shape[-1], cond_dims)
    marg = marginal_mixture(gmm, cdims)
    logp = marg.log_prob(points.to(gmm.means.device, torch.float64))  # (B, K)
    idx = logp.argmax(-1) if mode == "max" else logp.argmin(-1)
    return points.gather(1, idx.to(points.device).view(-1, 1, 1).expand(-1, 1, points.shape[-1])).squeeze(1)
