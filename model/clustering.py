"""Output clustering: batched k-means of decoded trajectories into M modes (paper Sec. III-C, reference section 4).

`kmeans` runs Lloyd's algorithm for the whole batch in one vectorised call (no loop over batch elements):
- init "kmeans++": greedy k-means++ (as sklearn: 2 + floor(ln M) candidates per centre, the one lowering the
  potential most is kept), every draw from the explicit generator;
  init "farthest": deterministic farthest-point seeding (first centre = the point nearest the batch element's mean).
- An empty cluster is re-seeded at the point farthest from its current centre (as sklearn); it stays empty only
  when there are fewer distinct points than clusters.
- Stops when no label changes (per batch element; converged elements leave the active set, so the
  remaining iterations only touch the others) or after max_iter iterations.

`cluster_trajectories` clusters (B, K, T, 2) samples on features subsampled every `feature_stride` steps (authors:
steps 0, 3, ..., 27), then computes per cluster the member mean at full resolution (centroid), the member share
(weight = count / K), and the per-step 2x2 member covariance (population, divided by the count) with its eigenvalues
floored at `min_var_m2` (a singleton gets min_var_m2 * I). An empty cluster gets weight 0, count 0, covariance
min_var_m2 * I and, as centroid, the mean of all K samples (finite, so downstream code needs no inf handling; the
authors use +inf instead). Deterministic for a given generator; generator=None uses the farthest-point init.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class KMeansResult:
    labels: torch.Tensor  # (B, K) long
    centres: torch.Tensor  # (B, M, F)
    inertia: torch.Tensor  # (B,) sum of squared distances to the assigned centre
    n_iter: int = 0


@dataclass
class ClusterResult:
    centroids: torch.Tensor  # (B, M, T, 2) member means, m
    weights: torch.Tensor  # (B, M) member share, rows sum to 1
    cov: torch.Tensor  # (B, M, T, 2, 2) member covariance per step, m^2
    counts: torch.Tensor  # (B, M) long
    labels: torch.Tensor  # (B, K) long


def _sqdist(x: torch.Tensor, c: torch.Tensor, x_sq: torch.Tensor | None = None) -> torch.Tensor:
    """(B, K, M) squared Euclidean distances between x (B, K, F) and c (B, M, F), clamped at 0.

    x_sq: (B, K, 1) precomputed squared norms of x (computed here when None).
    """
    if x_sq is None:
        x_sq = (x * x).sum(-1, keepdim=True)
    d = torch.baddbmm(x_sq + (c * c).sum(-1).unsqueeze(1), x, c.transpose(1, 2), alpha=-2.0)
    return d.clamp_min(0.0)


def _gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, K, F), idx (B, L) -> (B, L, F)."""
    return x[torch.arange(x.shape[0], device=x.device).unsqueeze(1), idx]


def _draw(weights: torch.Tensor, n: int, generator: torch.Generator) -> torch.Tensor:
    """(B, n) indices drawn proportionally to weights (B, K); uniform where a row is all zero."""
    w = weights.to(torch.float64)
    zero = w.sum(-1, keepdim=True) <= 0
    w = torch.where(zero, torch.ones_like(w), w)
    return torch.multinomial(w.to(generator.device), n, replacement=True, generator=generator).to(weights.device)


def _init_kmeanspp(x: torch.Tensor, x_sq: torch.Tensor, M: int, generator: torch.Generator) -> torch.Tensor:
    B, K, _ = x.shape
    n_trials = 2 + int(math.log(M))
    first = _draw(torch.ones(B, K, device=x.device), 1, generator)
    centres = [_gather_points(x, first)]
    closest = _sqdist(x, centres[0], x_sq).squeeze(-1)  # (B, K)
    for _ in range(1, M):
        cand = _draw(closest, n_trials, generator)  # (B, L)
        d_cand = _sqdist(x, _gather_points(x, cand), x_sq)  # (B, K, L)
        pot = torch.minimum(closest.unsqueeze(-1), d_cand).sum(1)  # (B, L)
        best = pot.argmin(-1, keepdim=True)  # (B, 1)
        chosen = cand.gather(1, best)
        centres.append(_gather_points(x, chosen))
        closest = torch.minimum(closest, d_cand.gather(2, best.unsqueeze(1).expand(-1, K, 1)).squeeze(-1))
    return torch.cat(centres, dim=1)


def _init_farthest(x: torch.Tensor, x_sq: torch.Tensor, M: int) -> torch.Tensor:
    first = _sqdist(x, x.mean(1, keepdim=True), x_sq).squeeze(-1).argmin(-1, keepdim=True)  # (B, 1)
    centres = [_gather_points(x, first)]
    closest = _sqdist(x, centres[0], x_sq).squeeze(-1)
    for _ in range(1, M):
        nxt = closest.argmax(-1, keepdim=True)
        c = _gather_points(x, nxt)
        centres.append(c)
        closest = torch.minimum(closest, _sqdist(x, c, x_sq).squeeze(-1))
    return torch.cat(centres, dim=1)


def _update_centres(x: torch.Tensor, labels: torch.Tensor, old: torch.Tensor, M: int) -> tuple:
    """Member means (B, M, F) (the old centre where a cluster is empty) and counts (B, M)."""
    member = (labels.unsqueeze(1) == torch.arange(M, device=x.device).view(1, M, 1)).to(x.dtype)  # (B, M, K)
    counts = member.sum(-1)  # (B, M)
    sums = member @ x  # (B, M, F)
    centres = torch.where(counts.unsqueeze(-1) > 0, sums / counts.clamp_min(1.0).unsqueeze(-1), old)
    return centres, counts


def _assign(x: torch.Tensor, x_sq: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(B, K) index of the nearest centre (first one on ties, like argmin).

    Distances are laid out (B, M, K) so that the running minimum over the few centres runs on contiguous slices
    (much faster than argmin over a short last dimension).
    """
    M = centres.shape[1]
    c_sq = (centres * centres).sum(-1, keepdim=True)  # (B, M, 1)
    d = torch.baddbmm(c_sq + x_sq.transpose(1, 2), centres, x.transpose(1, 2), alpha=-2.0)  # (B, M, K)
    if M > 32:
        return d.argmin(1)
    best = d[:, 0]
    idx = torch.zeros_like(best, dtype=torch.long)
    for m in range(1, M):
        closer = d[:, m] < best
        best = torch.where(closer, d[:, m], best)
        idx.masked_fill_(closer, m)
    return idx


def _reseed_empty(
    x: torch.Tensor, x_sq: torch.Tensor, labels: torch.Tensor, centres: torch.Tensor, counts: torch.Tensor
) -> tuple:
    """Move each empty cluster to the point farthest from its assigned centre (distinct points per cluster)."""
    empty = counts == 0  # (B, M)
    if not bool(empty.any()):
        return centres, labels
    d_own = _sqdist(x, centres, x_sq).gather(2, labels.unsqueeze(-1)).squeeze(-1)  # (B, K)
    n_empty = int(empty.sum(-1).max())
    far = d_own.topk(min(n_empty, x.shape[1]), dim=-1)  # (B, E)
    rank = empty.long().cumsum(-1) - 1  # (B, M) position among the empty clusters
    rank = rank.clamp(0, far.indices.shape[1] - 1)
    pick = far.indices.gather(1, rank)  # (B, M)
    usable = empty & (far.values.gather(1, rank) > 0)
    new_c = _gather_points(x, pick)
    centres = torch.where(usable.unsqueeze(-1), new_c, centres)
    labels = _sqdist(x, centres, x_sq).argmin(-1)
    return centres, labels


def kmeans(
    x: torch.Tensor,
    M: int,
    generator: torch.Generator | None,
    max_iter: int = 100,
    init: str = "kmeans++",
) -> KMeansResult:
    """Batched k-means of x (B, K, F) into M clusters per batch element.

    Args:
        x: (B, K, F) points; float32 or float64.
        M: clusters per batch element, 1 <= M <= K.
        generator: explicit torch.Generator for init "kmeans++" (required there); unused by "farthest".
        max_iter: Lloyd iterations at most.
        init: "kmeans++" or "farthest".
    Returns:
        KMeansResult(labels (B, K), centres (B, M, F), inertia (B,), n_iter).
    """
    if x.dim() != 3:
        raise ValueError(f"x must be (B, K, F); got {tuple(x.shape)}")
    B, K, _ = x.shape
    if not 1 <= M <= K:
        raise ValueError(f"M must be in [1, K={K}]; got M={M}")
    if not bool(torch.isfinite(x).all()):
        raise ValueError("kmeans: x contains non-finite values")
    x_sq = (x * x).sum(-1, keepdim=True)  # (B, K, 1)
    if init == "kmeans++":
        if generator is None:
            raise ValueError("kmeans init 'kmeans++' needs an explicit torch.Generator (or use init='farthest')")
        centres = _init_kmeanspp(x, x_sq, M, generator)
    elif init == "farthest":
        centres = _init_farthest(x, x_sq, M)
    else:
        raise ValueError(f"init must be 'kmeans++' or 'farthest'; got {init!r}")
    labels = _assign(x, x_sq, centres)  # (B, K)
    # working set: all elements at first, compacted to the unconverged ones whenever they halve
    work = torch.arange(B, device=x.device)
    wx, wsq, wl, wc = x, x_sq, labels, centres
    n_iter = 0
    for n_iter in range(1, max_iter + 1):  # noqa: B007 - n_iter is reported
        ca, counts = _update_centres(wx, wl, wc, M)
        la = wl
        if bool((counts == 0).any()):
            ca, la = _reseed_empty(wx, wsq, wl, ca, counts)
            ca, _ = _update_centres(wx, la, ca, M)
        new = _assign(wx, wsq, ca)
        changed = (new != wl).any(-1)  # an unchanged element is a fixed point of Lloyd's iteration
        wl, wc = new, ca
        n_changed = int(changed.sum())
        if n_changed == 0:
            break
        if n_changed <= work.numel() // 2:
            labels[work], centres[work] = wl, wc
            keep = changed.nonzero().squeeze(1)
            work, wx, wsq, wl, wc = work[keep], wx[keep], wsq[keep], wl[keep], wc[keep]
    if wl is not labels:  # max_iter == 0 leaves the working set aliased to the outputs
        labels[work], centres[work] = wl, wc
    centres, _ = _update_centres(x, labels, centres, M)
    own = _gather_points(centres, labels)  # (B, K, F)
    inertia = (x - own).pow(2).sum((1, 2))
    return KMeansResult(labels=labels, centres=centres, inertia=inertia, n_iter=n_iter)


def _floor_cov(cov: torch.Tensor, min_var: float) -> torch.Tensor:
    """Symmetrise (..., 2, 2) covariances and clamp their eigenvalues at min_var (closed-form 2x2 eigensystem).

    With eigenvalues l1 >= l2 and spectral projector P1 = (S - l2 I) / (l1 - l2) (I / 2 when l1 == l2),
    the result is max(l1, min_var) P1 + max(l2, min_var) (I - P1).
    """
    a, d = cov[..., 0, 0], cov[..., 1, 1]
    b = 0.5 * (cov[..., 0, 1] + cov[..., 1, 0])
    half_tr = 0.5 * (a + d)
    r = torch.sqrt(((0.5 * (a - d)) ** 2 + b * b).clamp_min(1e-30))  # clamp: finite gradient at r = 0
    l1, l2 = half_tr + r, half_tr - r
    degenerate = r <= 1e-12 * half_tr.abs().clamp_min(1e-30)
    safe_r = torch.where(degenerate, torch.ones_like(r), 2.0 * r)
    p_a = torch.where(degenerate, torch.full_like(a, 0.5), (a - l2) / safe_r)
    p_b = torch.where(degenerate, torch.zeros_like(b), b / safe_r)
    p_d = torch.where(degenerate, torch.full_like(d, 0.5), (d - l2) / safe_r)
    e1, e2 = l1.clamp_min(min_var), l2.clamp_min(min_var)
    out_a = e1 * p_a + e2 * (1.0 - p_a)
    out_b = (e1 - e2) * p_b
    out_d = e1 * p_d + e2 * (1.0 - p_d)
    return torch.stack([torch.stack([out_a, out_b], -1), torch.stack([out_b, out_d], -1)], -2)


def cluster_trajectories(
    samples: torch.Tensor,
    M: int,
    generator: torch.Generator | None,
    feature_stride: int = 3,
    min_var_m2: float = 0.01,
    max_iter: int = 100,
) -> ClusterResult:
    """Cluster decoded trajectories (B, K, T, 2) into M modes (module docstring for every convention)."""
    if samples.dim() != 4 or samples.shape[-1] != 2:
        raise ValueError(f"samples must be (B, K, T, 2); got {tuple(samples.shape)}")
    if feature_stride < 1:
        raise ValueError(f"feature_stride must be >= 1; got {feature_stride}")
    if min_var_m2 <= 0:
        raise ValueError(f"min_var_m2 must be positive; got {min_var_m2}")
    B, K, T, _ = samples.shape
    feats = samples[:, :, ::feature_stride].reshape(B, K, -1)  # (B, K, F)
    init = "kmeans++" if generator is not None else "farthest"
    res = kmeans(feats.detach(), M, generator, max_iter=max_iter, init=init)
    onehot = torch.nn.functional.one_hot(res.labels, M).to(samples.dtype)  # (B, K, M)
    counts = onehot.sum(1)  # (B, M)
    flat = samples.reshape(B, K, T * 2)
    sums = onehot.transpose(1, 2) @ flat  # (B, M, T*2)
    mean_all = samples.mean(1, keepdim=True).expand(B, M, T, 2)
    centroids = torch.where(
        (counts > 0).view(B, M, 1, 1), (sums / counts.clamp_min(1.0).unsqueeze(-1)).view(B, M, T, 2), mean_all
    )
    member_centroid = centroids[torch.arange(B, device=samples.device).unsqueeze(1), res.labels]  # (B, K, T, 2)
    dev = samples - member_centroid  # (B, K, T, 2)
    outer = (dev.unsqueeze(-1) * dev.unsqueeze(-2)).reshape(B, K, T * 4)
    cov = (onehot.transpose(1, 2) @ outer) / counts.clamp_min(1.0).unsqueeze(-1)
    cov = _floor_cov(cov.view(B, M, T, 2, 2), min_var_m2)
    return ClusterResult(
        centroids=centroids,
        weights=counts / K,
        cov=cov,
        counts=counts.long(),
        labels=res.labels,
    )
