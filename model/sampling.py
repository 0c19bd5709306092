"""Latent sampling: unscented sigma points (CUAE) and random reparameterised draws (CVAE).

Sigma points of N(mean, L L^T) (paper Sec. III-A.2, reference implementation 1.2-1.4):
    index 0          : mean
    index 1 .. D     : mean + s * L[:, j]   (j-th COLUMN of the factor, j = 1..D)
    index D+1 .. 2D  : mean - s * L[:, j]
with s = sqrt(D + lam). The paper uses lam = 0; the authors' code lam = 1e-3 and the ROWS of L (identical for the
diagonal factors every trained model uses). Columns are the right choice: with them the weighted points reproduce
the covariance L L^T exactly.

Selecting K < 2D+1 points (`select_sigma_points`):
    "all"                      K == 2D+1, the points unchanged.
    "random_pairs"             K even: K/2 distinct random axes per batch element, [+a_1..+a_K/2, -a_1..-a_K/2].
    "mean_random_pairs"        K odd: [mean, +a_1..+a_(K-1)/2, -a_1..-a_(K-1)/2].
    "top_variance_pairs"       like random_pairs with the K/2 axes of largest scale (descending, ties by index).
    "mean_top_variance_pairs"  like mean_random_pairs with the top-variance axes.
    "random"                   K distinct random indices out of 2D+1 (the authors' `random`), sorted.
Random choices are drawn per batch element from the explicit torch.Generator (never a global RNG).
"""

from __future__ import annotations

import math

import torch

HEURISTICS = (
    "all",
    "random_pairs",
    "mean_random_pairs",
    "top_variance_pairs",
    "mean_top_variance_pairs",
    "random",
)


def _is_diag(mean: torch.Tensor, scale: torch.Tensor) -> bool:
    if scale.shape == mean.shape:
        return True
    if scale.dim() == mean.dim() + 1 and scale.shape[-2:] == (mean.shape[-1], mean.shape[-1]):
        return False
    raise ValueError(
        f"scale must have the mean's shape {tuple(mean.shape)} (diagonal std) or {tuple(mean.shape)} + "
        f"({mean.shape[-1]},) (lower-triangular factor); got {tuple(scale.shape)}"
    )


def sigma_scale(D: int, lam: float = 0.0) -> float:
    """s = sqrt(D + lam), the spread of the sigma points in units of the factor's columns."""
    if D + lam <= 0:
        raise ValueError(f"lam must be > -D (D={D}); got lam={lam}")
    return math.sqrt(D + lam)


def sigma_points(mean: torch.Tensor, scale: torch.Tensor, lam: float = 0.0) -> torch.Tensor:
    """The 2D+1 sigma points of N(mean, L L^T) in the documented order.

    Args:
        mean: (..., D)
        scale: (..., D) diagonal standard deviations, or (..., D, D) lower-triangular factor L.
        lam: UT scaling lambda (paper 0.0; authors' code 1e-3).
    Returns:
        (..., 2D+1, D): [mean, mean + s*L[:, 1..D], mean - s*L[:, 1..D]], s = sqrt(D + lam).
    """
    D = mean.shape[-1]
    s = sigma_scale(D, lam)
    if _is_diag(mean, scale):
        offsets = torch.diag_embed(scale) * s  # (..., D, D), row j = s * std_j * e_j
    else:
        offsets = scale.transpose(-1, -2) * s  # row j = s * (column j of L)
    centre = mean.unsqueeze(-2)  # (..., 1, D)
    return torch.cat([centre, centre + offsets, centre - offsets], dim=-2)


def unscented_weights(D: int, lam: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Unscented-transform weights (alpha=1, beta=0 form) for the 2D+1 points of `sigma_points`.

    w_0 = lam / (D + lam), w_i = 1 / (2 (D + lam)) for i >= 1; the same for mean and covariance. They sum to 1 and
    reproduce mean and covariance exactly: sum_i w_i x_i = mu, sum_i w_i (x_i - mu)(x_i - mu)^T = L L^T.

    Returns:
        (w_mean (2D+1,), w_cov (2D+1,)) float64.
    """
    sigma_scale(D, lam)
    w = torch.full((2 * D + 1,), 1.0 / (2.0 * (D + lam)), dtype=torch.float64)
    w[0] = lam / (D + lam)
    return w, w.clone()


def _random_axes(batch_shape: torch.Size, D: int, n: int, generator: torch.Generator | None) -> torch.Tensor:
    """(..., n) distinct axes in [0, D) per batch element, in random order."""
    if generator is None:
        raise ValueError("random sigma-point heuristics need an explicit torch.Generator (generator=None given)")
    keys = torch.rand((*batch_shape, D), generator=generator, device=generator.device)
    return keys.argsort(dim=-1)[..., :n]


def _top_axes(scale_diag: torch.Tensor | None, batch_shape: torch.Size, D: int, n: int) -> torch.Tensor:
    if scale_diag is None:
        raise ValueError("top_variance heuristics need scale_diag (..., D) (the per-axis std)")
    if scale_diag.shape[-1] != D:
        raise ValueError(f"scale_diag must end in D={D}; got {tuple(scale_diag.shape)}")
    sd = scale_diag.expand(*batch_shape, D)
    return torch.sort(sd, dim=-1, descending=True, stable=True).indices[..., :n]


def _pair_indices(axes: torch.Tensor, D: int, with_mean: bool) -> torch.Tensor:
    plus = axes + 1
    minus = axes + 1 + D
    parts = [plus, minus]
    if with_mean:
        parts.insert(0, torch.zeros_like(axes[..., :1]))
    return torch.cat(parts, dim=-1)


def selection_indices(
    batch_shape: torch.Size,
    D: int,
    K: int,
    heuristic: str,
    generator: torch.Generator | None = None,
    scale_diag: torch.Tensor | None = None,
) -> torch.Tensor:
    """Indices (..., K) into the 2D+1 sigma points chosen by `heuristic` (see the module docstring)."""
    n_points = 2 * D + 1
    if heuristic not in HEURISTICS:
        raise ValueError(f"heuristic must be one of {HEURISTICS}; got {heuristic!r}")
    if not 1 <= K <= n_points:
        raise ValueError(f"K must be in [1, 2D+1={n_points}]; got K={K}")
    if heuristic == "all":
        if K != n_points:
            raise ValueError(f"heuristic 'all' needs K == 2D+1 = {n_points}; got K={K}")
        return torch.arange(n_points).expand(*batch_shape, n_points)
    if heuristic == "random":
        if generator is None:
            raise ValueError("heuristic 'random' needs an explicit torch.Generator")
        keys = torch.rand((*batch_shape, n_points), generator=generator, device=generator.device)
        return keys.argsort(dim=-1)[..., :K].sort(dim=-1).values.cpu()
    with_mean = heuristic.startswith("mean_")
    if with_mean and K % 2 != 1:
        raise ValueError(f"heuristic {heuristic!r} needs an odd K (mean plus pairs); got K={K}")
    if not with_mean and K % 2 != 0:
        raise ValueError(f"heuristic {heuristic!r} needs an even K (pairs without the mean); got K={K}")
    n_axes = (K - 1) // 2 if with_mean else K // 2
    if heuristic.endswith("random_pairs"):
        axes = _random_axes(batch_shape, D, n_axes, generator).cpu()
    else:
        axes = _top_axes(scale_diag, batch_shape, D, n_axes).cpu()
    return _pair_indices(axes, D, with_mean)


def select_sigma_points(
    points: torch.Tensor,
    K: int,
    heuristic: str,
    generator: torch.Generator | None = None,
    scale_diag: torch.Tensor | None = None,
) -> torch.Tensor:
    """Choose K of the 2D+1 sigma points per batch element.

    Args:
        points: (..., 2D+1, D) from `sigma_points`.
        K: number of points to keep.
        heuristic: one of HEURISTICS (module docstring).
        generator: required by the random heuristics.
        scale_diag: (..., D) per-axis std, required by the top-variance heuristics.
    Returns:
        (..., K, D)
    """
    D = points.shape[-1]
    if points.shape[-2] != 2 * D + 1:
        raise ValueError(f"points must be (..., 2D+1, D); got {tuple(points.shape)}")
    batch_shape = points.shape[:-2]
    if heuristic == "all":
        selection_indices(batch_shape, D, K, heuristic)
        return points
    idx = selection_indices(batch_shape, D, K, heuristic, generator, scale_diag).to(points.device)  # (..., K)
    return torch.gather(points, -2, idx.unsqueeze(-1).expand(*idx.shape, D))


def axis_scale(mean: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Per-axis spread (..., D): the std for a diagonal scale, the column norms of a full factor."""
    if _is_diag(mean, scale):
        return scale
    return torch.linalg.vector_norm(scale, dim=-2)


def sample_sigma(
    mean: torch.Tensor,
    scale: torch.Tensor,
    K: int,
    heuristic: str,
    lam: float = 0.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """K sigma points (..., K, D) of N(mean, L L^T): `sigma_points` then `select_sigma_points`.

    The top-variance heuristics rank the axes by `axis_scale` (column norms of L, the std when diagonal).
    Differentiable w.r.t. mean and scale.
    """
    points = sigma_points(mean, scale, lam)
    scale_diag = axis_scale(mean, scale).detach() if "top_variance" in heuristic else None
    return select_sigma_points(points, K, heuristic, generator, scale_diag)


def sample_random(
    mean: torch.Tensor, scale: torch.Tensor, K: int, generator: torch.Generator | None
) -> torch.Tensor:
    """K reparameterised draws z = mean + L eps, eps ~ N(0, I) (the CVAE's random sampling).

    Args:
        mean: (..., D)
        scale: (..., D) diagonal std or (..., D, D) lower-triangular factor.
        K: samples per batch element.
        generator: explicit torch.Generator (required).
    Returns:
        (..., K, D), differentiable w.r.t. mean and scale.
    """
    if generator is None:
        raise ValueError("sample_random needs an explicit torch.Generator (generator=None given)")
    if K < 1:
        raise ValueError(f"K must be >= 1; got {K}")
    diag = _is_diag(mean, scale)
    D = mean.shape[-1]
    eps = torch.randn((*mean.shape[:-1], K, D), generator=generator, device=generator.device, dtype=mean.dtype)
    eps = eps.to(mean.device)  # (..., K, D)
    if diag:
        return mean.unsqueeze(-2) + eps * scale.unsqueeze(-2)
    return mean.unsqueeze(-2) + eps @ scale.transpose(-1, -2)
