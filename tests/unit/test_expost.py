"""EM fitting, conditioning and persistence of ex-post mixtures (model/expost.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from sklearn.mixture import GaussianMixture as SkGMM

from model.expost import (
    EMConfig,
    FittedGMM,
    condition_gmm,
    cxp_pairs,
    fit_gmm,
    initial_gmm,
    load_mixture,
    pair_latents,
    save_mixture,
    select_condition_point,
)


def _known_mixture(g: torch.Generator, C: int = 3, D: int = 4, sep: float = 8.0) -> FittedGMM:
    A = torch.randn(C, D, D, generator=g, dtype=torch.float64) / D**0.5
    covs = A @ A.transpose(-1, -2) + 0.2 * torch.eye(D, dtype=torch.float64)
    means = sep * torch.randn(C, D, generator=g, dtype=torch.float64)
    w = torch.softmax(torch.randn(C, generator=g, dtype=torch.float64) * 0.3, 0)
    return FittedGMM(weights=w, means=means, covs=covs)


def _sample(gmm: FittedGMM, n: int, g: torch.Generator) -> torch.Tensor:
    return gmm.to_mixture().sample(n, g)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_em_recovers_known_mixture(dtype: str, gen: torch.Generator) -> None:
    truth = _known_mixture(gen)
    x = _sample(truth, 6000, gen)
    fit = fit_gmm(x, EMConfig(n_components=3, dtype=dtype, chunk_size=1000), gen)
    assert fit.converged and fit.n_iter == len(fit.loglik_history)
    # EM is monotone up to the rounding of the mean log-likelihood over 6,000 points: in float32 that is about 1e-5
    # and its sign depends on the CPU's kernels (an AMD EPYC gives -4.3e-5 on the last step, an Intel one did not)
    slack = 1e-4 if dtype == "float32" else 1e-9
    assert all(b >= a - slack for a, b in zip(fit.loglik_history, fit.loglik_history[1:], strict=False))
    order = torch.cdist(truth.means, fit.means).argmin(1)
    assert sorted(order.tolist()) == [0, 1, 2]
    assert torch.allclose(fit.means[order], truth.means, atol=0.1)
    assert torch.allclose(fit.covs[order], truth.covs, atol=0.1)
    assert torch.allclose(fit.weights[order], truth.weights, atol=0.03)


def test_em_matches_sklearn_loglik(gen: torch.Generator) -> None:
    truth = _known_mixture(gen, C=4, D=3, sep=3.0)
    x = _sample(truth, 4000, gen)
    cfg = EMConfig(n_components=4, tol=1e-6, max_iter=300, dtype="float64")
    init = initial_gmm(x, cfg, gen)
    ours = fit_gmm(x, cfg, None, init=init)
    sk = SkGMM(
        4,
        covariance_type="full",
        tol=1e-6,
        max_iter=300,
        reg_covar=cfg.reg_covar,
        weights_init=init.weights.numpy(),
        means_init=init.means.numpy(),
        precisions_init=np.linalg.inv(init.covs.numpy()),
    ).fit(x.numpy())
    assert ours.mean_log_likelihood(x) == pytest.approx(sk.score(x.numpy()), abs=1e-4)
    # the float32 path reaches the same optimum
    ours32 = fit_gmm(x, EMConfig(n_components=4, tol=1e-6, max_iter=300), None, init=init)
    assert ours32.mean_log_likelihood(x) == pytest.approx(sk.score(x.numpy()), abs=1e-3)
    progress: list = []
    short = EMConfig(n_components=4, max_iter=3, tol=0.0)
    fit_gmm(x, short, None, progress=lambda i, ll: progress.append(i), init=init)
    assert progress == [1, 2, 3]


def test_em_bad_input_raises(gen: torch.Generator) -> None:
    with pytest.raises(ValueError, match="n_components"):
        fit_gmm(torch.randn(3, 2), EMConfig(n_components=5), gen)
    with pytest.raises(ValueError, match="non-finite"):
        fit_gmm(torch.full((10, 2), float("nan")), EMConfig(n_components=2), gen)
    with pytest.raises(ValueError, match="dtype"):
        fit_gmm(torch.randn(10, 2), EMConfig(n_components=2, dtype="float16"), gen)
    with pytest.raises(ValueError, match="Generator"):
        fit_gmm(torch.randn(10, 2), EMConfig(n_components=2), None)


def _block_conditional(mu: torch.Tensor, S: torch.Tensor, c: torch.Tensor, d1: int) -> tuple:
    S11, S12, S21, S22 = S[:d1, :d1], S[:d1, d1:], S[d1:, :d1], S[d1:, d1:]
    inv = torch.linalg.inv(S22)
    return mu[:d1] + S12 @ inv @ (c - mu[d1:]), S11 - S12 @ inv @ S21


def test_conditioning_matches_block_formulas(gen: torch.Generator) -> None:
    joint = _known_mixture(gen, C=3, D=5, sep=2.0)
    cond = torch.randn(4, 2, generator=gen, dtype=torch.float64)
    mix = condition_gmm(joint, cond)
    assert mix.means.shape == (4, 3, 3) and mix.scale_tril.shape == (4, 3, 3, 3)
    for b in range(4):
        for c in range(3):
            m, S = _block_conditional(joint.means[c], joint.covs[c], cond[b], 3)
            assert torch.allclose(mix.means[b, c], m)
            assert torch.allclose(mix.covariances[b, c], S)
        marg = torch.stack(
            [
                torch.distributions.MultivariateNormal(joint.means[c, 3:], joint.covs[c, 3:, 3:]).log_prob(cond[b])
                for c in range(3)
            ]
        )
        want = torch.softmax(joint.weights.log() + marg, 0)
        assert torch.allclose(mix.weights[b], want)
    # "first" conditions on the leading dims
    first = condition_gmm(joint, cond, cond_dims="first")
    perm = [2, 3, 4, 0, 1]
    swapped = FittedGMM(joint.weights, joint.means[:, perm], joint.covs[:, perm][:, :, perm])
    assert torch.allclose(first.means, condition_gmm(swapped, cond).means)


def test_conditioning_matches_samples_from_the_joint(gen: torch.Generator) -> None:
    joint = _known_mixture(gen, C=2, D=3, sep=1.5)
    z = _sample(joint, 400000, gen)  # (n, 3)
    c0 = torch.tensor([0.3, -0.2], dtype=torch.float64)
    near = ((z[:, 1:] - c0).norm(dim=-1) < 0.08)
    assert int(near.sum()) > 300
    emp = z[near, 0]
    mix = condition_gmm(joint, c0.unsqueeze(0))
    w, m, v = mix.weights[0], mix.means[0, :, 0], mix.covariances[0, :, 0, 0]
    mean = (w * m).sum()
    var = (w * (v + m * m)).sum() - mean**2
    assert float(emp.mean()) == pytest.approx(float(mean), abs=0.08)
    assert float(emp.var()) == pytest.approx(float(var), rel=0.12)


def test_select_condition_point_max_and_min(gen: torch.Generator) -> None:
    joint = _known_mixture(gen, C=2, D=4, sep=2.0)
    pts = torch.stack([joint.means[0, 2:], joint.means[0, 2:] + 50.0, joint.means[1, 2:] + 0.1]).unsqueeze(0)
    assert torch.equal(select_condition_point(joint, pts, "min")[0], pts[0, 1])
    best = select_condition_point(joint, pts, "max")[0]
    assert not torch.equal(best, pts[0, 1])
    with pytest.raises(ValueError, match="mode"):
        select_condition_point(joint, pts, "median")


def test_cxp_pairs(gen: torch.Generator) -> None:
    post = torch.randn(3, 5, 2, generator=gen)
    prior = post[:, torch.tensor([4, 2, 0, 1, 3])] + 0.01
    hung = cxp_pairs(post, prior, pairing="hungarian").view(3, 5, 4)
    assert torch.allclose(hung[..., 2:], post + 0.01, atol=1e-6)
    perm = cxp_pairs(post, prior, gen, n_permutations=500).view(3, 5, 4)
    assert torch.equal(perm[..., :2], post)
    assert cxp_pairs(post, prior, pairing="index").shape == (15, 4)
    ind = pair_latents(post, prior, torch.Generator().manual_seed(3), "independent")
    again = pair_latents(post, prior, torch.Generator().manual_seed(3), "independent")
    assert torch.equal(ind, again)  # seeded, deterministic
    # every element's prior points are a permutation of its own prior points
    assert torch.equal(ind.sort(1).values, prior.sort(1).values)
    with pytest.raises(ValueError, match="pairing"):
        pair_latents(post, prior, gen, "nearest")
    with pytest.raises(ValueError, match="Generator"):
        pair_latents(post, prior, None, "independent")


def _toy_sigma_pairs(pairing: str) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Toy joint Gaussian latents, D=32: contexts vary little (std 0.45) against a broad prior (std 1.2), the
    posterior shifts by 0.3 e and has std 0.8-1.2 (its variances sum to about 32.4). All 65 sigma points of each
    posterior and prior, paired by `pairing`. Returns (pairs (N*65, 64), condition points (n, 32), mean posterior
    variance sum)."""
    from model.sampling import sigma_points

    g = torch.Generator().manual_seed(0)
    N, D = 120, 32
    s = 0.45 * torch.randn(N, D, generator=g, dtype=torch.float64)
    e = torch.randn(N, D, generator=g, dtype=torch.float64)
    sq = 0.8 + 0.4 * torch.rand(N, D, generator=g, dtype=torch.float64)
    sp = torch.full((N, D), 1.2, dtype=torch.float64)
    zq, zp = sigma_points(s + 0.3 * e, sq), sigma_points(s, sp)  # (N, 65, D)
    pairs = cxp_pairs(zq, zp, torch.Generator().manual_seed(1), pairing=pairing)
    return pairs, zp[:16, 0], float((sq**2).sum(-1).mean())


@pytest.mark.parametrize("pairing", ["independent", "index", "permutations"])
def test_cxp_conditional_draws_keep_the_posterior_spread(pairing: str) -> None:
    """The trace of the covariance of conditional draws against the posterior's own variances (issue 9, 3.1).

    Index pairing makes the posterior point an affine function of the prior point within a sample, so the
    conditional collapses (trace ~3.5 against ~32.4); the product coupling ("independent") keeps the spread (~40:
    the posterior's own variance plus the spread of posterior means among contexts that fit the prior point). The
    authors' best of 1000 permutations prefers close pairs and sits in between (~26 with one component).
    """
    pairs, cond_pts, post_var_sum = _toy_sigma_pairs(pairing)
    gmm = fit_gmm(pairs, EMConfig(n_components=1, max_iter=3, dtype="float64"), torch.Generator().manual_seed(2))
    draws = condition_gmm(gmm, cond_pts, "last").sample(2000, torch.Generator().manual_seed(3))  # (n, B, 32)
    trace = float(draws.var(0).sum(-1).mean())
    assert 30.0 < post_var_sum < 35.0
    if pairing == "independent":
        assert trace >= post_var_sum
    elif pairing == "index":
        assert trace < 0.25 * post_var_sum
    else:
        assert 0.25 * post_var_sum < trace < post_var_sum


def test_save_load_roundtrip_and_refusals(tmp_path, gen: torch.Generator) -> None:
    gmm = _known_mixture(gen)
    gmm.loglik_history = [-3.0, -2.5]
    st, js = save_mixture(tmp_path / "cxp", gmm, {"latent_dim": 2})
    back, meta = load_mixture(tmp_path / "cxp")
    assert meta == {"latent_dim": 2} and back.loglik_history == [-3.0, -2.5]
    assert torch.equal(back.covs, gmm.covs) and torch.equal(back.means, gmm.means)
    save_mixture(tmp_path / "d" / "", gmm, {})
    load_mixture(tmp_path / "d")
    info = json.loads(js.read_text())
    info["format_version"] = 99
    js.write_text(json.dumps(info))
    with pytest.raises(ValueError, match="cxp.json"):
        load_mixture(tmp_path / "cxp")
    info["format_version"] = 1
    info["dim"] = 7
    js.write_text(json.dumps(info))
    with pytest.raises(ValueError, match="shapes"):
        load_mixture(tmp_path / "cxp")
    js.write_text("{broken")
    with pytest.raises(ValueError, match="line 1"):
        load_mixture(tmp_path / "cxp")
    with pytest.raises(ValueError, match="not found"):
        load_mixture(tmp_path / "missing")
