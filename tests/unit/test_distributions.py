"""Diagonal Gaussians, Gaussian mixtures and the GMM loss terms (model/distributions.py)."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from model.distributions import (
    GaussianMixture,
    diag_gaussian_log_prob,
    gaussian_nll_2d,
    gmm_kl_terms,
    gmm_reconstruction_terms,
    kl_diag_gaussians,
)

D_ = torch.distributions


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), D=st.integers(1, 6))
def test_kl_zero_for_equal_positive_otherwise_and_matches_torch(seed: int, D: int) -> None:
    g = torch.Generator().manual_seed(seed)
    mu_q, mu_p, lv_q, lv_p = torch.randn(4, 3, D, generator=g, dtype=torch.float64).unbind(0)
    assert torch.allclose(kl_diag_gaussians(mu_q, lv_q, mu_q, lv_q), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    kl = kl_diag_gaussians(mu_q, lv_q, mu_p, lv_p)
    assert bool((kl > 0).all())
    q = D_.Independent(D_.Normal(mu_q, (0.5 * lv_q).exp()), 1)
    p = D_.Independent(D_.Normal(mu_p, (0.5 * lv_p).exp()), 1)
    assert torch.allclose(kl, D_.kl_divergence(q, p))
    x = torch.randn(3, D, generator=g, dtype=torch.float64)
    assert torch.allclose(diag_gaussian_log_prob(x, mu_q, lv_q), q.log_prob(x))


def _random_mixture(g: torch.Generator, batch: tuple = (), C: int = 3, D: int = 2) -> GaussianMixture:
    A = torch.randn(*batch, C, D, D, generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2) + 0.3 * torch.eye(D, dtype=torch.float64)
    return GaussianMixture.from_covariances(
        torch.randn(*batch, C, generator=g, dtype=torch.float64),
        3 * torch.randn(*batch, C, D, generator=g, dtype=torch.float64),
        cov,
    )


def test_mixture_log_prob_matches_torch_and_samples_match_moments(gen: torch.Generator) -> None:
    mix = _random_mixture(gen, batch=(2,))
    comps = D_.MultivariateNormal(mix.means, scale_tril=mix.scale_tril)
    ref = D_.MixtureSameFamily(D_.Categorical(logits=mix.log_weights), comps)
    x = torch.randn(5, 2, 2, generator=gen, dtype=torch.float64)
    assert torch.allclose(mix.log_prob(x), ref.log_prob(x))
    assert mix.component_log_prob(x).shape == (5, 2, 3)
    z = mix.sample(40000, gen)  # (n, 2, D)
    assert z.shape == (40000, 2, 2)
    assert torch.allclose(z.mean(0), ref.mean, atol=0.1)
    w = mix.weights.unsqueeze(-1).unsqueeze(-1)
    second = (w * (mix.covariances + mix.means.unsqueeze(-1) * mix.means.unsqueeze(-2))).sum(-3)
    cov = second - ref.mean.unsqueeze(-1) * ref.mean.unsqueeze(-2)
    for b in range(2):
        assert torch.allclose(torch.cov(z[:, b].T), cov[b], rtol=0.05, atol=0.15)
    again = mix.sample(10, torch.Generator().manual_seed(5))
    assert torch.equal(again, mix.sample(10, torch.Generator().manual_seed(5)))
    diag = GaussianMixture.diagonal(torch.zeros(3), torch.zeros(3, 2), torch.ones(3, 2))
    assert diag.log_prob(torch.zeros(2)).item() == pytest.approx(-math.log(2 * math.pi))


def test_mixture_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="log_weights"):
        GaussianMixture(torch.zeros(2), torch.zeros(3, 2), torch.eye(2).expand(3, 2, 2))
    with pytest.raises(ValueError, match="scale_tril"):
        GaussianMixture(torch.zeros(3), torch.zeros(3, 2), torch.eye(3).expand(3, 3, 3))


def test_gaussian_nll_2d_matches_torch_and_is_stable(gen: torch.Generator) -> None:
    A = torch.randn(50, 2, 2, generator=gen, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2) + 0.01 * torch.eye(2, dtype=torch.float64)
    err = torch.randn(50, 2, generator=gen, dtype=torch.float64)
    ref = -D_.MultivariateNormal(torch.zeros(2, dtype=torch.float64), cov).log_prob(err)
    assert torch.allclose(gaussian_nll_2d(err, cov), ref)
    singular = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    assert bool(torch.isfinite(gaussian_nll_2d(torch.tensor([0.1, 0.1]), singular)))


def test_gmm_kl_terms(gen: torch.Generator) -> None:
    B, C, D = 4, 3, 5
    pm, pl = torch.randn(B, C, D, generator=gen), torch.randn(B, C, D, generator=gen)
    qm, ql = torch.randn(B, C, D, generator=gen), torch.randn(B, C, D, generator=gen)
    pw, qw = torch.randn(B, C, generator=gen), torch.randn(B, C, generator=gen)
    win = torch.tensor([0, 2, 1, 2])
    out = gmm_kl_terms(pw, pm, pl, qw, qm, ql, win)
    per_c = kl_diag_gaussians(pm, pl, qm, ql)
    assert torch.allclose(out["kl_component"], per_c[torch.arange(B), win])
    ref_w = D_.kl_divergence(D_.Categorical(logits=pw), D_.Categorical(logits=qw))
    assert torch.allclose(out["kl_weights"], ref_w, atol=1e-6)
    assert torch.allclose(gmm_kl_terms(pw, pm, pl, qw, qm, ql, None)["kl_component"], per_c.sum(-1))
    same = gmm_kl_terms(pw, pm, pl, pw, pm, pl, win)
    assert torch.allclose(same["kl_component"], torch.zeros(B), atol=1e-6)
    assert torch.allclose(same["kl_weights"], torch.zeros(B), atol=1e-6)


def test_gmm_reconstruction_terms_pick_the_closest_component() -> None:
    T = 30
    gt = torch.zeros(2, T, 2)
    centroids = torch.zeros(2, 3, T, 2)
    centroids[:, 0] += 5.0
    centroids[0, 1] += 0.5  # batch 0: component 2 is exact
    centroids[1, 2] += 3.0  # batch 1: component 1 is exact
    cov = torch.eye(2).expand(2, 3, T, 2, 2)
    logw = torch.log(torch.tensor([[0.1, 0.1, 0.8], [0.2, 0.6, 0.2]]))
    out = gmm_reconstruction_terms(centroids, cov, logw, gt)
    assert out["winner"].tolist() == [2, 1]
    assert torch.allclose(out["nll_winner"], torch.full((2,), math.log(2 * math.pi)))
    assert bool((out["kl_onehot"] > 0).all())
    confident = gmm_reconstruction_terms(centroids, cov, torch.log(torch.tensor([[1e-9, 1e-9, 1.0]] * 2)), gt)
    assert confident["kl_onehot"][0] < out["kl_onehot"][0]
    authors = gmm_reconstruction_terms(centroids, cov, logw, gt, authors_direction=True)
    assert bool((authors["kl_onehot"] > 0).all())


def test_sample_with_factors_shared_across_the_batch(gen: torch.Generator) -> None:
    base = _random_mixture(gen, C=3, D=2)
    B = 4
    means = base.means.expand(B, 3, 2) + torch.arange(B, dtype=torch.float64).view(B, 1, 1)
    shared = GaussianMixture(base.log_weights.expand(B, 3), means, base.scale_tril.expand(B, 3, 2, 2))
    full = GaussianMixture(base.log_weights.expand(B, 3), means, base.scale_tril.expand(B, 3, 2, 2).clone())
    a = shared.sample(64, torch.Generator().manual_seed(3))
    b = full.sample(64, torch.Generator().manual_seed(3))
    assert a.shape == (64, B, 2) and torch.allclose(a, b)
