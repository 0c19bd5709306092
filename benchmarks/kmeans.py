"""Batched k-means (model.clustering) vs a loop of sklearn KMeans per sample, on decoded-trajectory features.

Data: B samples x 65 trajectories x 30 steps, made by unrolling the kinematic bicycle model (model.kinematics)
from a random speed with 2 to 8 manoeuvres per sample (mean acceleration and steering per manoeuvre, noise per
trajectory). Features as in clustering: every 3rd step (20-D), float32. Both cluster into 6 with k-means++ and
n_init=1 (ours: one batched call; sklearn: KMeans(6, n_init=1, init="k-means++", algorithm="lloyd") per sample).
The two run alternately, `rounds` times (new seeds each round); speedup = median sklearn time / median ours;
inertia = mean over samples and rounds (a single k-means++ run varies by a few per cent per seed, for both).

    python -m benchmarks.kmeans [--quick]
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from benchmarks.common import environment, timed, write_result
from model.clustering import cluster_trajectories, kmeans
from model.kinematics import rollout

K, T, M, STRIDE = 65, 30, 6, 3


def make_trajectories(B: int, g: torch.Generator) -> torch.Tensor:
    """(B, K, T, 2) multimodal trajectories in metres."""
    n_modes = torch.randint(2, 9, (B,), generator=g)
    mode_accel = torch.randn(B, 8, generator=g) * 1.5
    mode_steer = torch.randn(B, 8, generator=g) * 0.08
    pick = (torch.rand(B, K, generator=g) * n_modes.unsqueeze(1)).long()  # (B, K)
    accel = mode_accel.gather(1, pick).unsqueeze(-1) + 0.3 * torch.randn(B, K, T, generator=g)
    steer = mode_steer.gather(1, pick).unsqueeze(-1) + 0.01 * torch.randn(B, K, T, generator=g)
    speed0 = (torch.rand(B, 1, generator=g) * 13 + 2).expand(B, K)
    xy, _, _ = rollout(torch.stack([accel, steer], -1), speed0, torch.full((B, K), 4.5), 0.1)
    return xy


def run_ours(feats: torch.Tensor, seed: int) -> torch.Tensor:
    return kmeans(feats, M, torch.Generator().manual_seed(seed), max_iter=100, init="kmeans++").inertia


def run_sklearn(feats: np.ndarray, seed: int) -> np.ndarray:
    out = np.empty(feats.shape[0])
    for b in range(feats.shape[0]):
        km = KMeans(M, n_init=1, init="k-means++", max_iter=100, algorithm="lloyd", random_state=seed + b)
        out[b] = km.fit(feats[b]).inertia_
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="128 samples, 1 round (under a minute)")
    ap.add_argument("--samples", type=int, default=None, help="batch size B (default 1024; 128 with --quick)")
    ap.add_argument("--rounds", type=int, default=None, help="alternating rounds (default 3; 1 with --quick)")
    ap.add_argument("--threads", type=int, default=1, help="threads, both sides (1: shared box)")
    args = ap.parse_args(argv)
    B = args.samples or (128 if args.quick else 1024)
    rounds = args.rounds or (1 if args.quick else 3)
    torch.set_num_threads(args.threads)
    samples = make_trajectories(B, torch.Generator().manual_seed(0))
    feats = samples[:, :, ::STRIDE].reshape(B, K, -1).contiguous()  # (B, K, 20) float32
    feats_np = feats.numpy()
    ours_s, sk_s = [], []
    inertia_ours, inertia_sk = [], []  # mean inertia per round (different seeds per round)
    with threadpool_limits(args.threads):
        run_ours(feats[:8], 0)  # warm-up (allocator, kernels) for both sides
        run_sklearn(feats_np[:8], 0)
        for r in range(rounds):
            inertia, t = timed(lambda r=r: run_ours(feats, 1000 * r))
            ours_s.append(t)
            inertia_ours.append(float(inertia.double().mean()))
            inertia, t = timed(lambda r=r: run_sklearn(feats_np, 1000 * r))
            sk_s.append(t)
            inertia_sk.append(float(np.mean(inertia)))
        _, full_s = timed(lambda: cluster_trajectories(samples, M, torch.Generator().manual_seed(0)))
    mean_ours = statistics.fmean(inertia_ours)
    mean_sk = statistics.fmean(inertia_sk)
    result = {
        "quick": args.quick,
        "samples": B,
        "trajectories": K,
        "steps": T,
        "clusters": M,
        "feature_dim": int(feats.shape[-1]),
        "rounds": rounds,
        "threads": args.threads,
        "ours_s": ours_s,
        "sklearn_s": sk_s,
        "ours_median_s": statistics.median(ours_s),
        "sklearn_median_s": statistics.median(sk_s),
        "speedup": statistics.median(sk_s) / statistics.median(ours_s),
        "inertia_ours_per_round": inertia_ours,
        "inertia_sklearn_per_round": inertia_sk,
        "inertia_ours_mean": mean_ours,
        "inertia_sklearn_mean": mean_sk,
        "inertia_gap": (mean_ours - mean_sk) / mean_sk,  # positive when ours is worse
        "cluster_trajectories_s": full_s,  # k-means + full-resolution centroids, weights, 2x2 covariances
        "init": "k-means++ (greedy, 2+ln(M) trials) both, n_init=1, max_iter=100",
        "env": environment(),
    }
    write_result("kmeans", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
