"""Frechet distance between two Gaussians fitted to feature sets (the FID of Inception pool features).

    d^2 = |mu1 - mu2|^2 + tr(S1) + tr(S2) - 2 tr( (S1 S2)^(1/2) )

The trace term is computed as tr( (S1^(1/2) S2 S1^(1/2))^(1/2) ) = sum of the square roots of the eigenvalues of
the symmetric PSD matrix S1^(1/2) S2 S1^(1/2), with S1^(1/2) from a symmetric eigendecomposition and negative
round-off eigenvalues clamped at 0. This equals the scipy.linalg.sqrtm form of pytorch-fid but needs no complex
arithmetic and no epsilon offset, so it stays stable for near-singular (rank-deficient, N < F) covariances.
Everything runs in float64.
"""

from __future__ import annotations

import numpy as np
import torch


def _as64(a: torch.Tensor | np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a) if not isinstance(a, torch.Tensor) else a).to("cpu", torch.float64)


def gaussian_stats(features: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean (F,) and unbiased covariance (F, F) of features (N, F), float64 (N >= 2)."""
    f = _as64(features)
    if f.dim() != 2 or f.shape[0] < 2:
        raise ValueError(f"features must be (N, F) with N >= 2; got {tuple(f.shape)}")
    if not bool(torch.isfinite(f).all()):
        raise ValueError("features contain non-finite values")
    mu = f.mean(0)
    d = f - mu
    cov = d.T @ d / (f.shape[0] - 1)
    return mu, cov


def _sqrt_psd(s: torch.Tensor) -> torch.Tensor:
    evals, evecs = torch.linalg.eigh(0.5 * (s + s.T))
    return (evecs * evals.clamp_min(0.0).sqrt()) @ evecs.T


def frechet_distance(
    mu1: torch.Tensor | np.ndarray,
    cov1: torch.Tensor | np.ndarray,
    mu2: torch.Tensor | np.ndarray,
    cov2: torch.Tensor | np.ndarray,
) -> float:
    """Squared Frechet distance between N(mu1, cov1) and N(mu2, cov2) (module docstring), clamped at 0."""
    m1, m2, s1, s2 = _as64(mu1), _as64(mu2), _as64(cov1), _as64(cov2)
    F = m1.shape[-1]
    if m1.shape != (F,) or m2.shape != (F,) or s1.shape != (F, F) or s2.shape != (F, F):
        raise ValueError(
            f"shapes must be mu (F,), cov (F, F) for both sets; got {tuple(m1.shape)}, {tuple(s1.shape)}, "
            f"{tuple(m2.shape)}, {tuple(s2.shape)}"
        )
    r1 = _sqrt_psd(s1)
    inner = r1 @ (0.5 * (s2 + s2.T)) @ r1
    tr_sqrt = torch.linalg.eigvalsh(0.5 * (inner + inner.T)).clamp_min(0.0).sqrt().sum()
    d2 = (m1 - m2).pow(2).sum() + torch.trace(s1) + torch.trace(s2) - 2.0 * tr_sqrt
    return max(float(d2), 0.0)


def frechet_distance_features(a: torch.Tensor | np.ndarray, b: torch.Tensor | np.ndarray) -> float:
    """Frechet distance between the Gaussians of two feature sets (N1, F) and (N2, F)."""
    return frechet_distance(*gaussian_stats(a), *gaussian_stats(b))
