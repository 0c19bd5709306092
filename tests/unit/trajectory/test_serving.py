"""service.scoring: minADE/minFDE by hand, NLL against scipy's multivariate normal."""

import numpy as np
from scipy.stats import multivariate_normal

from service.scoring import displacement_errors, mixture_nll


def test_displacement_errors_by_hand():
    fut = np.zeros((3, 2))
    xy = np.stack([np.full((3, 2), [3.0, 4.0]), np.array([[0.0, 0], [0, 1], [0, 2]])])  # (M=2, T=3, 2)
    mask = np.array([True, True, False])
    ade, fde = displacement_errors(xy, fut, mask)
    assert ade == 0.5 and fde == 1.0  # mode 1: errors 0, 1 on the valid steps; last valid step is t=1


def test_mixture_nll_matches_scipy():
    rng = np.random.default_rng(0)
    M, T = 3, 4
    xy, fut = rng.normal(size=(M, T, 2)), rng.normal(size=(T, 2))
    a = rng.normal(size=(M, T, 2, 2))
    cov = a @ a.transpose(0, 1, 3, 2) + 0.5 * np.eye(2)
    prob = np.array([0.5, 0.3, 0.2])
    mask = np.ones(T, bool)
    ref = -np.log(sum(prob[m] * np.prod([multivariate_normal(xy[m, t], cov[m, t]).pdf(fut[t]) for t in range(T)])
                      for m in range(M))) / T
    np.testing.assert_allclose(mixture_nll(xy, cov, prob, fut, mask), ref, rtol=1e-9)
