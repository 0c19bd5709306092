"""Sigma points and random reparameterised samples (model/sampling.py)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from model.sampling import (
    sample_random,
    sample_sigma,
    select_sigma_points,
    selection_indices,
    sigma_points,
    unscented_weights,
)


def _random_tril(D: int, g: torch.Generator) -> torch.Tensor:
    A = torch.randn(D, D, generator=g, dtype=torch.float64)
    return torch.linalg.cholesky(A @ A.T + 0.1 * torch.eye(D, dtype=torch.float64))


@settings(max_examples=30, deadline=None)
@given(D=st.integers(1, 8), lam=st.sampled_from([0.0, 1e-3, 0.5, 2.0]), seed=st.integers(0, 2**16), full=st.booleans())
def test_weighted_points_reproduce_mean_and_covariance(D: int, lam: float, seed: int, full: bool) -> None:
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(D, generator=g, dtype=torch.float64)
    if full:
        L = _random_tril(D, g)
        cov = L @ L.T
    else:
        L = torch.rand(D, generator=g, dtype=torch.float64) + 0.05
        cov = torch.diag(L**2)
    pts = sigma_points(mean, L, lam)  # (2D+1, D)
    w_m, w_c = unscented_weights(D, lam)
    assert torch.allclose(w_m.sum(), torch.tensor(1.0, dtype=torch.float64))
    mu = (w_m.unsqueeze(-1) * pts).sum(0)
    dev = pts - mu
    cov_hat = (w_c.view(-1, 1, 1) * dev.unsqueeze(-1) * dev.unsqueeze(-2)).sum(0)
    assert torch.allclose(mu, mean, atol=1e-10)
    assert torch.allclose(cov_hat, cov, atol=1e-9)


def test_order_uses_columns_of_the_factor(gen: torch.Generator) -> None:
    D, lam = 3, 1e-3
    L = _random_tril(D, gen)
    mean = torch.zeros(D, dtype=torch.float64)
    pts = sigma_points(mean, L, lam)
    s = (D + lam) ** 0.5
    assert torch.equal(pts[0], mean)
    for j in range(D):
        assert torch.allclose(pts[1 + j], s * L[:, j])
        assert torch.allclose(pts[1 + D + j], -s * L[:, j])


def test_diagonal_equals_full_diagonal_factor(gen: torch.Generator) -> None:
    mean = torch.randn(2, 5, 4, generator=gen)
    std = torch.rand(2, 5, 4, generator=gen) + 0.1
    assert torch.allclose(sigma_points(mean, std), sigma_points(mean, torch.diag_embed(std)))


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="scale"):
        sigma_points(torch.zeros(3), torch.ones(4))
    with pytest.raises(ValueError, match="lam"):
        unscented_weights(2, -3.0)
    pts = sigma_points(torch.zeros(4), torch.ones(4))
    with pytest.raises(ValueError, match="even"):
        select_sigma_points(pts, 5, "random_pairs", torch.Generator())
    with pytest.raises(ValueError, match="odd"):
        select_sigma_points(pts, 4, "mean_random_pairs", torch.Generator())
    with pytest.raises(ValueError, match="Generator"):
        select_sigma_points(pts, 4, "random_pairs", None)
    with pytest.raises(ValueError, match="scale_diag"):
        select_sigma_points(pts, 4, "top_variance_pairs")
    with pytest.raises(ValueError, match="2D\\+1"):
        select_sigma_points(pts, 5, "all")
    with pytest.raises(ValueError, match="heuristic"):
        select_sigma_points(pts, 5, "nope")
    with pytest.raises(ValueError, match="Generator"):
        sample_random(torch.zeros(3), torch.ones(3), 4, None)


@pytest.mark.parametrize("heuristic,K", [("random_pairs", 6), ("mean_random_pairs", 7), ("random", 5)])
def test_random_selection_structure_and_determinism(heuristic: str, K: int) -> None:
    B, D = 16, 8
    idx1 = selection_indices(torch.Size([B]), D, K, heuristic, torch.Generator().manual_seed(3))
    idx2 = selection_indices(torch.Size([B]), D, K, heuristic, torch.Generator().manual_seed(3))
    assert torch.equal(idx1, idx2)
    assert idx1.shape == (B, K)
    for row in idx1:
        assert len(set(row.tolist())) == K  # distinct points
    if heuristic != "random":
        off = 1 if heuristic.startswith("mean_") else 0
        if off:
            assert bool((idx1[:, 0] == 0).all())
        n = (K - off) // 2
        plus, minus = idx1[:, off : off + n], idx1[:, off + n :]
        assert torch.equal(minus, plus + D)  # pairs on the same axis, [+axes, -axes]
        assert bool((plus >= 1).all() and (plus <= D).all())
    # different batch elements get different draws
    assert len({tuple(r.tolist()) for r in idx1}) > 1


def test_top_variance_pairs_pick_largest_axes() -> None:
    mean = torch.zeros(2, 4)
    std = torch.tensor([[0.1, 3.0, 2.0, 0.5], [1.0, 1.0, 0.2, 5.0]])
    pts = sample_sigma(mean, std, 5, "mean_top_variance_pairs")
    assert torch.equal(pts[:, 0], mean)
    # batch 0: axes 1 then 2; batch 1: axis 3 then axis 0 (tie with 1 broken by index)
    s = 2.0
    assert torch.allclose(pts[0, 1], torch.tensor([0.0, s * 3.0, 0.0, 0.0]))
    assert torch.allclose(pts[0, 2], torch.tensor([0.0, 0.0, s * 2.0, 0.0]))
    assert torch.allclose(pts[1, 1], torch.tensor([0.0, 0.0, 0.0, s * 5.0]))
    assert torch.allclose(pts[1, 2], torch.tensor([s * 1.0, 0.0, 0.0, 0.0]))
    assert torch.allclose(pts[:, 3:], -pts[:, 1:3])


def test_mean_random_pairs_with_all_axes_is_a_permutation_of_all_points(gen: torch.Generator) -> None:
    D = 6
    mean, std = torch.randn(3, D, generator=gen), torch.rand(3, D, generator=gen) + 0.1
    sel = sample_sigma(mean, std, 2 * D + 1, "mean_random_pairs", generator=gen)
    full = sigma_points(mean, std)
    for b in range(3):
        a = sorted(map(tuple, sel[b].tolist()))
        c = sorted(map(tuple, full[b].tolist()))
        assert a == c


def test_sample_random_moments_and_gradients(gen: torch.Generator) -> None:
    D, K = 3, 20000
    mean = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64, requires_grad=True)
    L = _random_tril(D, gen).requires_grad_(True)
    z = sample_random(mean, L, K, gen)  # (K, D)
    assert z.shape == (K, D)
    assert torch.allclose(z.mean(0), mean, atol=0.1)
    assert torch.allclose(torch.cov(z.T), L @ L.T, atol=0.15)
    z.sum().backward()
    assert mean.grad is not None and L.grad is not None
    z1 = sample_random(torch.zeros(2, D), torch.ones(2, D), 4, torch.Generator().manual_seed(1))
    z2 = sample_random(torch.zeros(2, D), torch.ones(2, D), 4, torch.Generator().manual_seed(1))
    assert z1.shape == (2, 4, D) and torch.equal(z1, z2)
