"""Batched k-means and trajectory clustering (model/clustering.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sklearn.cluster import KMeans

from model.clustering import cluster_trajectories, kmeans


def _blobs(B: int, per: int, M: int, F: int, g: torch.Generator, spread: float = 20.0) -> tuple:
    centres = torch.randn(B, M, F, generator=g, dtype=torch.float64) * spread
    x = centres.repeat_interleave(per, dim=1) + torch.randn(B, M * per, F, generator=g, dtype=torch.float64)
    truth = torch.arange(M).repeat_interleave(per).expand(B, -1)
    return x, truth


def _same_partition(a: torch.Tensor, b: torch.Tensor) -> bool:
    return len(set(zip(a.tolist(), b.tolist(), strict=True))) == len(set(b.tolist()))


@pytest.mark.parametrize("init", ["kmeans++", "farthest"])
def test_recovers_well_separated_clusters(init: str, gen: torch.Generator) -> None:
    x, truth = _blobs(8, 10, 5, 4, gen)
    res = kmeans(x, 5, gen if init == "kmeans++" else None, init=init)
    for b in range(8):
        assert _same_partition(res.labels[b], truth[b])
    assert res.centres.shape == (8, 5, 4) and res.inertia.shape == (8,)


def test_inertia_matches_sklearn(gen: torch.Generator) -> None:
    x, _ = _blobs(6, 12, 4, 6, gen, spread=2.0)  # overlapping: a real optimisation problem
    ours = kmeans(x, 4, gen).inertia
    sk = []
    for b in range(6):
        km = KMeans(4, n_init=10, random_state=0).fit(x[b].numpy())
        sk.append(km.inertia_)
    ratio = ours.numpy() / np.array(sk)
    assert float(np.mean(ratio)) <= 1.05  # single seeded run vs sklearn's best of 10
    # our reported inertia is the true inertia of our labels
    r = kmeans(x, 4, gen)
    recomputed = ((x - r.centres.gather(1, r.labels.unsqueeze(-1).expand(-1, -1, 6))) ** 2).sum((-1, -2))
    assert torch.allclose(r.inertia, recomputed)


def test_deterministic_and_handles_duplicates() -> None:
    x = torch.zeros(2, 10, 3)
    x[0, 5:] = 1.0  # only two distinct points in batch 0, all equal in batch 1
    a = kmeans(x, 3, torch.Generator().manual_seed(1))
    b = kmeans(x, 3, torch.Generator().manual_seed(1))
    assert torch.equal(a.labels, b.labels) and torch.equal(a.centres, b.centres)
    assert torch.allclose(a.inertia, torch.zeros(2))
    assert bool(torch.isfinite(a.centres).all())


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match="M must"):
        kmeans(torch.zeros(1, 3, 2), 4, torch.Generator())
    with pytest.raises(ValueError, match="Generator"):
        kmeans(torch.zeros(1, 3, 2), 2, None, init="kmeans++")
    with pytest.raises(ValueError, match="non-finite"):
        kmeans(torch.full((1, 3, 2), float("nan")), 2, None, init="farthest")
    with pytest.raises(ValueError, match="samples"):
        cluster_trajectories(torch.zeros(2, 5, 3), 2, None)


def test_cluster_trajectories_statistics(gen: torch.Generator) -> None:
    B, K, T, M = 3, 65, 30, 6
    modes = torch.randn(B, M, 1, 2, generator=gen) * 30 * torch.arange(1, T + 1).view(1, 1, T, 1) / T
    labels = torch.randint(0, M, (B, K), generator=gen)
    samples = modes.gather(1, labels.view(B, K, 1, 1).expand(B, K, T, 2)) + 0.5 * torch.randn(B, K, T, 2, generator=gen)
    res = cluster_trajectories(samples, M, gen)
    assert res.centroids.shape == (B, M, T, 2) and res.cov.shape == (B, M, T, 2, 2)
    assert torch.allclose(res.weights.sum(-1), torch.ones(B))
    assert torch.equal(res.counts.sum(-1), torch.full((B,), K))
    for b in range(B):
        for m in range(M):
            members = samples[b, res.labels[b] == m]
            if len(members) == 0:
                continue
            assert torch.allclose(res.centroids[b, m], members.mean(0), atol=1e-5)
            if len(members) > 2:
                dev = members[:, 7] - members[:, 7].mean(0)
                want = dev.T @ dev / len(members)
                ev = torch.linalg.eigvalsh(want)
                if bool((ev > 0.011).all()):
                    assert torch.allclose(res.cov[b, m, 7], want, atol=1e-4)
    assert bool((torch.linalg.eigvalsh(res.cov) >= 0.01 - 1e-6).all())
    # deterministic
    again = cluster_trajectories(samples, M, torch.Generator().manual_seed(0))
    first = cluster_trajectories(samples, M, torch.Generator().manual_seed(0))
    assert torch.equal(again.labels, first.labels)
    det = cluster_trajectories(samples, M, None)
    assert torch.equal(det.labels, cluster_trajectories(samples, M, None).labels)


def test_empty_cluster_gets_zero_weight_and_finite_centroid() -> None:
    samples = torch.zeros(1, 4, 30, 2)
    samples[0, 2:] = 1.0  # two distinct trajectories, three clusters
    res = cluster_trajectories(samples, 3, None)
    assert sorted(res.counts[0].tolist()) == [0, 2, 2]
    empty = int((res.counts[0] == 0).nonzero()[0])
    assert res.weights[0, empty] == 0
    assert torch.allclose(res.centroids[0, empty], samples[0].mean(0))
    assert torch.allclose(res.cov[0, empty], 0.01 * torch.eye(2).expand(30, 2, 2))


def test_gradients_are_finite_with_singletons_and_empty_clusters(gen: torch.Generator) -> None:
    samples = torch.randn(2, 7, 30, 2, generator=gen, dtype=torch.float64)
    samples[0, 1:4] = samples[0, 0]  # duplicates: an isotropic zero covariance
    samples = samples.requires_grad_(True)
    res = cluster_trajectories(samples, 5, gen)
    (res.centroids.sum() + res.cov.sum()).backward()
    assert bool(torch.isfinite(samples.grad).all())
