"""FID pipeline: a set against itself ~ 0, growing with a shift; exact low-rank path = model.frechet; real Inception."""

from __future__ import annotations

import pytest
import torch

from model.frechet import frechet_distance, gaussian_stats
from model.image.fid import RandomFeatures, compute_features, fid, fid_from_features, low_rank_fid


def images(gen, n=64):
    base = torch.rand(n, 3, 1, 1, generator=gen) * 0.6 + 0.2
    return (base + 0.1 * torch.rand(n, 3, 64, 64, generator=gen)).clamp(0, 1)


def test_fid_of_a_set_with_itself_is_zero_and_grows_with_shift(gen):
    feats = RandomFeatures(dim=16)
    a = images(gen)
    assert abs(fid(a, a, feats, batch_size=16)) < 1e-6
    b = images(gen)  # same distribution, other draw
    shifts = [fid(a, (b + s).clamp(0, 1), feats) for s in (0.0, 0.1, 0.25)]
    assert shifts[0] < shifts[1] < shifts[2]


def test_batching_does_not_change_features(gen):
    feats = RandomFeatures(dim=8)
    a = images(gen, 20)
    assert torch.allclose(compute_features(a, feats, 7), compute_features(a, feats, 50))
    u8 = (a * 255).round().to(torch.uint8)
    assert torch.allclose(compute_features(u8, feats, 50), compute_features(u8.float() / 255, feats, 50))


def test_low_rank_fid_matches_frechet(gen):
    a = torch.randn(30, 80, generator=gen, dtype=torch.float64)
    b = 1.5 * torch.randn(25, 80, generator=gen, dtype=torch.float64) + 0.3
    direct = frechet_distance(*gaussian_stats(a), *gaussian_stats(b))
    assert low_rank_fid(a, b) == pytest.approx(direct, rel=1e-6)
    assert fid_from_features(a, b) == pytest.approx(direct, rel=1e-6)
    big = torch.randn(200, 10, generator=gen, dtype=torch.float64)
    assert fid_from_features(big[:100], big[100:]) == pytest.approx(low_rank_fid(big[:100], big[100:]), rel=1e-6)


def test_bad_input():
    with pytest.raises(ValueError, match="at least 2"):
        compute_features(torch.rand(1, 3, 8, 8), RandomFeatures())
    with pytest.raises(ValueError, match=r"\(N, 3, H, W\)"):
        compute_features(torch.rand(4, 1, 8, 8), RandomFeatures())


@pytest.mark.slow
def test_real_inception_features(gen):
    from model.image.fid import InceptionFeatures

    net = InceptionFeatures()
    a = images(gen, 6)
    f = compute_features(a, net, batch_size=6)
    assert f.shape == (6, 2048) and torch.isfinite(f).all() and (f >= 0).all()  # post-ReLU pool features
    g = compute_features((a * 0.3).clamp(0, 1), net, batch_size=6)
    assert fid_from_features(f, f) == pytest.approx(0.0, abs=1e-6)
    assert fid_from_features(f, g) > 1.0
