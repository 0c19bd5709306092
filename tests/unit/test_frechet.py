"""Frechet distance (model/frechet.py) against a direct scipy.linalg.sqrtm computation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from model.frechet import frechet_distance, frechet_distance_features, gaussian_stats


def _scipy_fd(mu1, s1, mu2, s2) -> float:
    covmean = scipy.linalg.sqrtm(s1 @ s2)
    covmean = np.real(covmean)
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


def test_self_distance_is_zero() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(500, 16)) @ rng.normal(size=(16, 16))
    assert frechet_distance_features(a, a) == pytest.approx(0.0, abs=1e-8)
    # near-singular: fewer samples than features (rank-deficient covariance)
    b = rng.normal(size=(10, 32))
    assert frechet_distance_features(b, b) == pytest.approx(0.0, abs=1e-8)


def test_matches_scipy_sqrtm() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(400, 12)) @ rng.normal(size=(12, 12))
    b = rng.normal(loc=0.5, size=(300, 12)) @ rng.normal(size=(12, 12))
    mu1, s1 = (t.numpy() for t in gaussian_stats(a))
    mu2, s2 = (t.numpy() for t in gaussian_stats(b))
    assert np.allclose(s1, np.cov(a, rowvar=False)) and np.allclose(mu1, a.mean(0))
    want = _scipy_fd(mu1, s1, mu2, s2)
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(want, rel=1e-8)
    # symmetric, and the 1-D closed form (mu1 - mu2)^2 + (s1 - s2)^2
    assert frechet_distance(mu2, s2, mu1, s1) == pytest.approx(want, rel=1e-8)
    one = frechet_distance(np.array([1.0]), np.array([[4.0]]), np.array([3.0]), np.array([[9.0]]))
    assert one == pytest.approx(4.0 + 1.0)


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match="N >= 2"):
        gaussian_stats(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        gaussian_stats(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="shapes"):
        frechet_distance(np.zeros(2), np.eye(2), np.zeros(3), np.eye(3))
