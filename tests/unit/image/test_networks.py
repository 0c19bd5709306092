"""Encoder / decoder / prior shapes and the width multiplier."""

from __future__ import annotations

import pytest
import torch

from model.image.networks import AttributePrior, Decoder, NetConfig, PosteriorEncoder, init_weights


@pytest.mark.parametrize("width,latent", [(0.0625, 64), (0.125, 16)])
@torch.no_grad()
def test_shapes(width, latent, gen):
    cfg = NetConfig(latent_dim=latent, width=width)
    enc, dec, prior = PosteriorEncoder(cfg), Decoder(cfg), AttributePrior(cfg)
    x = torch.rand(3, 3, 64, 64, generator=gen)
    a = (torch.rand(3, 40, generator=gen) > 0.5).float()
    mu, logvar = enc(x, a)
    assert mu.shape == logvar.shape == (3, latent)
    y = dec(mu, a)
    assert y.shape == (3, 3, 64, 64) and float(y.min()) >= 0 and float(y.max()) <= 1
    pm, pl = prior(a)
    assert pm.shape == pl.shape == (3, latent)


def test_uae_channels_and_width():
    full = PosteriorEncoder(NetConfig(width=1.0))
    convs = [m for m in full.conv if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 64, 128, 256, 512, 1024]
    assert all(c.stride == (2, 2) and c.kernel_size == (3, 3) for c in convs)
    small = PosteriorEncoder(NetConfig(width=0.125))
    assert [m.out_channels for m in small.conv if isinstance(m, torch.nn.Conv2d)] == [4, 8, 16, 32, 64, 128]
    dec = Decoder(NetConfig(width=1.0))
    ups = [m for m in dec.deconv if isinstance(m, torch.nn.ConvTranspose2d)]
    assert [u.out_channels for u in ups] == [512, 256, 128, 3]


def test_prior_has_a_shared_first_layer_and_64_64_heads():
    prior = AttributePrior(NetConfig(latent_dim=64))
    assert prior.shared[0].in_features == 40 and prior.shared[0].out_features == 64
    for head in (prior.mu, prior.logvar):
        linears = [m for m in head if isinstance(m, torch.nn.Linear)]
        assert [(lin.in_features, lin.out_features) for lin in linears] == [(64, 64), (64, 64)]
    assert prior.mu[0] is not prior.logvar[0]


def test_seeded_init_is_deterministic():
    a = init_weights(Decoder(NetConfig(width=0.0625)), torch.Generator().manual_seed(3))
    b = init_weights(Decoder(NetConfig(width=0.0625)), torch.Generator().manual_seed(3))
    assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True))


def test_bad_config():
    with pytest.raises(ValueError, match="image_size"):
        NetConfig(image_size=32)
    with pytest.raises(ValueError, match="width"):
        NetConfig(width=0)
    with pytest.raises(ValueError, match="attributes_at"):
        NetConfig(attributes_at="decoder")



@torch.no_grad()
def test_attributes_at_the_input_are_constant_planes_beside_the_image(gen):
    enc = init_weights(PosteriorEncoder(NetConfig(width=0.0625, attributes_at="input")), gen).eval()
    assert enc.conv[0].in_channels == 3 + 40
    assert enc.fc_mu.in_features == enc.conv[-3].out_channels  # the attributes do not enter again at fc
    x = torch.rand(2, 3, 64, 64, generator=gen)
    a = (torch.rand(2, 40, generator=gen) > 0.5).float()
    mu, _ = enc(x, a)
    by_hand = enc.fc_mu(enc.conv(torch.cat([x, a[:, :, None, None].expand(-1, -1, 64, 64)], dim=1)).flatten(1))
    assert torch.allclose(mu, by_hand, atol=1e-6)
    nhwc = enc(x.contiguous(memory_format=torch.channels_last), a)[0]
    assert torch.allclose(nhwc, mu, atol=1e-5)  # the training recipe's layout gives the same posterior
    assert not torch.allclose(mu, enc(x, 1.0 - a)[0])  # the attributes reach the posterior
