"""CVAE / CUAE losses: sampling per model type, REC-dist vs REC-samples, KL and Frobenius regularisers."""

from __future__ import annotations

import math

import pytest
import torch

from model.image.cvae import ConditionalImageVAE, CVAEConfig, frobenius_regulariser
from model.image.networks import NetConfig, init_weights

NET = NetConfig(latent_dim=8, width=0.0625)


def model(**kw) -> ConditionalImageVAE:
    return init_weights(ConditionalImageVAE(CVAEConfig(net=NET, **kw)), torch.Generator().manual_seed(0))


def batch(gen, B=4):
    return torch.rand(B, 3, 64, 64, generator=gen), (torch.rand(B, 40, generator=gen) > 0.5).float()


def test_cuae_draws_random_distinct_sigma_points(gen):
    m = model(sampling="unscented", num_samples=4)
    mu, logvar = torch.randn(5, 8, generator=gen), torch.randn(5, 8, generator=gen) * 0.3
    z = m.latent_samples(mu, logvar, 4, gen)  # (5, 4, 8)
    std = torch.exp(0.5 * logvar)
    u = (z - mu[:, None]) / std[:, None]  # standardised offsets: 0 or +-s e_j
    s = math.sqrt(8 + 1e-3)
    nonzero = (u.abs() > 1e-4).sum(-1)
    assert (nonzero <= 1).all()
    assert torch.allclose(u.abs().amax(-1)[nonzero == 1], torch.full_like(u.abs().amax(-1)[nonzero == 1], s), atol=1e-4)
    for b in range(5):
        assert len({tuple(r.tolist()) for r in z[b].round(decimals=5)}) == 4


def test_cvae_draws_gaussian_samples(gen):
    m = model(sampling="random")
    z = m.latent_samples(torch.zeros(1, 8), torch.zeros(1, 8), 4000, gen)
    assert abs(float(z.mean())) < 0.05 and abs(float(z.std()) - 1) < 0.05


def test_rec_dist_is_at_most_rec_samples(gen):
    x, a = batch(gen)
    dist = model(sampling="unscented", reconstruction="dist").loss(x, a, torch.Generator().manual_seed(1))
    samp = model(sampling="unscented", reconstruction="samples").loss(x, a, torch.Generator().manual_seed(1))
    assert float(dist["rec"]) <= float(samp["rec"]) + 1e-7  # Jensen: MSE of the mean <= mean of the MSEs


@pytest.mark.parametrize("sampling,reg", [("random", "kl"), ("unscented", "frobenius")])
def test_loss_is_finite_and_trains(sampling, reg, gen):
    m = model(sampling=sampling, regulariser=reg)
    x, a = batch(gen, 4)
    opt = torch.optim.Adam(m.parameters(), 1e-2)
    first = None
    for _ in range(3):
        out = m.loss(x, a, gen)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        first = first if first is not None else float(out["rec"])
        assert math.isfinite(float(out["loss"].detach())) and float(out["reg"]) >= 0
    assert float(out["rec"]) < first


def test_regularisers_vanish_at_the_prior(gen):
    mu, logvar = torch.randn(3, 8, generator=gen), torch.randn(3, 8, generator=gen)
    assert torch.allclose(frobenius_regulariser(mu, logvar, mu, logvar), torch.full((3,), math.sqrt(64 * 1e-12)))
    other = frobenius_regulariser(mu + 1, logvar, mu, logvar)
    assert torch.allclose(other, torch.full((3,), math.sqrt(8.0)), atol=1e-5)
    from model.distributions import kl_diag_gaussians

    assert torch.allclose(kl_diag_gaussians(mu, logvar, mu, logvar), torch.zeros(3), atol=1e-6)


def test_bad_config():
    with pytest.raises(ValueError, match="sampling"):
        CVAEConfig(sampling="sigma")
    with pytest.raises(ValueError, match="regulariser"):
        CVAEConfig(regulariser="mmd")
    with pytest.raises(ValueError, match="unknown model config keys"):
        CVAEConfig.from_dict({"nope": 1})
