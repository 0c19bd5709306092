"""XP / CXP: paired encodings, and CXP conditioning on the attributes' prior encoding."""

from __future__ import annotations

import pytest
import torch

from model.expost import FittedGMM
from model.image.cvae import ConditionalImageVAE, CVAEConfig, std_of
from model.image.networks import NetConfig, init_weights
from model.image.xp import ExPostConfig, collect_encodings, condition_point, fit_cxp, fit_xp, sample_cxp, sample_xp


def tiny(sampling: str) -> ConditionalImageVAE:
    m = ConditionalImageVAE(CVAEConfig(net=NetConfig(latent_dim=4, width=0.0625), sampling=sampling))
    return init_weights(m, torch.Generator().manual_seed(0)).eval()


def _offsets(m, x, a, z_post, z_prior, S):
    with torch.no_grad():
        mu_q, lv_q = m.posterior(x.float() / 255, a)
        mu_p, lv_p = m.prior_params(a)
    u_q = (z_post.view(x.shape[0], S, -1) - mu_q[:, None]) / std_of(lv_q)[:, None]
    u_p = (z_prior.view(x.shape[0], S, -1) - mu_p[:, None]) / std_of(lv_p)[:, None]
    return u_q, u_p


def test_encodings_draw_posterior_and_prior_offsets_independently(gen):
    """Each block is a draw of its own distribution (sigma offsets +-s e_j for the CUAE); the two blocks no longer
    share one offset (which made z_post affine in z_prior within an image and collapsed the CXP conditional)."""
    for sampling in ("random", "unscented"):
        m = tiny(sampling)
        x = (torch.rand(6, 3, 64, 64, generator=gen) * 255).to(torch.uint8)
        a = (torch.rand(6, 40, generator=gen) > 0.5).float()
        cfg = ExPostConfig(samples_per_image=3)
        z_post, z_prior = collect_encodings(m, x, a, cfg, torch.Generator().manual_seed(5), batch_size=4)
        again = collect_encodings(m, x, a, cfg, torch.Generator().manual_seed(5), batch_size=4)
        assert torch.equal(z_post, again[0]) and torch.equal(z_prior, again[1])  # seeded
        assert z_post.shape == z_prior.shape == (18, 4)
        u_q, u_p = _offsets(m, x, a, z_post, z_prior, 3)
        assert not torch.allclose(u_q, u_p, atol=1e-3)
        if sampling == "unscented":  # every offset is one sigma offset: one nonzero axis of size s = sqrt(D)
            for u in (u_q, u_p):
                nonzero = (u.abs() > 1e-3).sum(-1)
                assert bool((nonzero <= 1).all())
                assert torch.allclose(u.abs().amax(-1)[nonzero == 1], torch.tensor(2.0), atol=1e-3)


def test_means_encodings_are_the_posterior_and_prior_means_one_per_image(gen):
    m = tiny("unscented")
    x = (torch.rand(6, 3, 64, 64, generator=gen) * 255).to(torch.uint8)
    a = (torch.rand(6, 40, generator=gen) > 0.5).float()
    cfg = ExPostConfig(encodings="means", samples_per_image=3)  # one pair per image whatever samples_per_image says
    z_post, z_prior = collect_encodings(m, x, a, cfg, torch.Generator().manual_seed(5), batch_size=4)
    with torch.no_grad():
        mu_q, mu_p = m.posterior(x.float() / 255, a)[0], m.prior_params(a)[0]
    assert z_post.shape == z_prior.shape == (6, 4)
    assert torch.allclose(z_post, mu_q, atol=1e-6) and torch.allclose(z_prior, mu_p, atol=1e-6)
    with pytest.raises(ValueError, match="encodings"):
        ExPostConfig(encodings="modes")


def test_pairing_is_selectable_and_validated():
    with pytest.raises(ValueError, match="pairing"):
        ExPostConfig(pairing="shared")
    assert ExPostConfig().pairing == "independent" and ExPostConfig().n_permutations == 1000


def test_cxp_conditions_on_the_prior_block(gen):
    """Joint Gaussian z_post = 2 z_prior + noise: conditioned samples follow the prior block, XP samples do not."""
    z_prior = torch.randn(4000, 2, generator=gen, dtype=torch.float64)
    z_post = 2 * z_prior + 0.1 * torch.randn(4000, 2, generator=gen, dtype=torch.float64)
    cfg = ExPostConfig(n_components=2, reg_covar=1e-6)  # (C=1 trips the core k-means++ init)
    cxp = fit_cxp(z_post, z_prior, cfg, gen)
    cond = torch.tensor([[1.0, -1.0], [-0.5, 0.25]])
    z = sample_cxp(cxp, cond, 500, gen)  # (2, 500, 2)
    assert z.shape == (2, 500, 2)
    assert torch.allclose(z.mean(1), 2 * cond, atol=0.1)
    assert torch.allclose(z.std(1), torch.full((2, 2), 0.1), atol=0.03)
    xp = fit_xp(z_post, cfg, gen)
    zx = sample_xp(xp, 2, 500, gen)
    assert zx.shape == (2, 500, 2) and zx.mean(1).abs().max() < 0.3  # ignores the condition


def test_conditional_weights_pick_the_matching_component(gen):
    """Two components, prior block at +-3: conditioning on +3 samples the posterior block of that component."""
    means = torch.tensor([[5.0, 3.0], [-5.0, -3.0]], dtype=torch.float64)
    covs = torch.eye(2, dtype=torch.float64).expand(2, 2, 2).clone() * 0.25
    gmm = FittedGMM(torch.tensor([0.5, 0.5], dtype=torch.float64), means, covs, [], True, 0)
    z = sample_cxp(gmm, torch.tensor([[3.0], [-3.0]]), 400, gen)
    assert float(z[0].mean()) > 4.5 and float(z[1].mean()) < -4.5


def test_condition_point_modes(gen):
    m = tiny("unscented")
    a = (torch.rand(3, 40, generator=gen) > 0.5).float()
    z = torch.randn(500, 8, generator=gen, dtype=torch.float64)
    gmm = fit_cxp(z[:, :4], z[:, 4:], ExPostConfig(n_components=2, max_iter=10), gen)
    mean = condition_point(m, gmm, a, "mean")
    with torch.no_grad():
        assert torch.allclose(mean, m.prior_params(a)[0])
    hi, lo = condition_point(m, gmm, a, "max"), condition_point(m, gmm, a, "min")
    assert hi.shape == lo.shape == (3, 4)
    lp_hi = gmm.to_mixture()  # the joint; compare marginal densities through the conditioned block
    from model.expost import marginal_mixture

    marg = marginal_mixture(gmm, torch.arange(4, 8))
    assert (marg.log_prob(hi.double()) >= marg.log_prob(lo.double())).all()
    assert lp_hi is not None
