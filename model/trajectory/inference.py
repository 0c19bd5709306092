"""From a trained CVAE to M weighted modes with per-step covariances (`ModePrediction`), per inference method.

Latents at inference are deterministic functions of each sample's own inputs, never of the batch:
- sigma-point variants use `sampling.infer_heuristic`: "all" points or top-variance pairs (deterministic), or a
  random heuristic (e.g. "random_pairs", the authors' rule at inference, the same as in training), whose axes are
  drawn from a generator seeded per sample (`sample_seeds`, salt SIGMA_SALT): a function of the sample alone;
- random variants (and CXP draws) use a torch.Generator seeded per sample from a hash of that sample's target
  arrays (`sample_seeds`), so a target alone or inside any batch gets the same draws.

Methods (`inference.method`) and how weights and covariances are formed:
- "raw": the K decoded samples are the modes; uniform weights 1/K (the paper has none); covariance raw_sigma_m^2 I
  (the fixed sigma the model was trained with).
- "clusters": k-means of the K decoded samples into M (deterministic farthest-point init); weight = member share
  (count / K, the paper's "ratios of members"); covariance = member covariance per step, eigenvalues floored at
  cluster_min_var_m2.
- "cxp": the fitted joint mixture over [posterior; prior] latents is conditioned on the prior latent (sigma point or
  sample) of highest marginal density (`cxp_cut` "max", paper; "min" = authors' code); cxp_samples latents are drawn
  from the conditional mixture (per-sample generator), decoded and clustered as above.
- "gmm": per latent component, K samples or sigma points are decoded; the mode is their centroid, its covariance the
  population covariance + gmm_min_var_m2 I (as in training), its weight the prior component weight.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import torch

from model.clustering import cluster_trajectories
from model.data.batch import TrajectoryBatch
from model.sampling import sample_sigma
from model.trajectory.calibration import tempered
from model.trajectory.config import InferenceConfig, ModelConfig
from model.trajectory.cvae import TrajectoryCVAE
from model.trajectory.heads import LatentDist
from model.trajectory.losses import component_moments
from model.trajectory.mode_merge import merge_close_modes
from model.types import ModePrediction

QUANTUM_M = 1e-6  # float64 decodes are rounded to this grid before any discrete choice (clustering)
LATENT_QUANTUM = 1e-9  # prior latents are rounded to this grid before the CXP cut is chosen
_SEED_FIELDS = ("hist_xy", "hist_yaw", "hist_speed", "hist_mask", "size", "speed", "agent_type")


def _as_float64(a: np.ndarray) -> np.ndarray:
    return a.astype(np.float64) if a.dtype.kind == "f" else a


def sample_seeds(batch: TrajectoryBatch, salt: int = 0) -> list[int]:
    """One 63-bit seed per sample from a hash of its target arrays (batch-independent).

    Float fields are hashed as float64 whatever the network's precision, so a float32 and a float64 predictor draw
    the same latents for the same sample."""
    arrays = [_as_float64(getattr(batch, name).detach().cpu().numpy()) for name in _SEED_FIELDS]
    seeds = []
    for b in range(batch.batch_size):
        h = hashlib.blake2b(digest_size=8, key=salt.to_bytes(8, "little"))
        for a in arrays:
            h.update(np.ascontiguousarray(a[b]).tobytes())
        seeds.append(int.from_bytes(h.digest(), "little") >> 1)
    return seeds


def per_sample_normal(seeds: list[int], shape: tuple[int, ...], like: torch.Tensor) -> torch.Tensor:
    """Standard normal noise (B, *shape), row b drawn from its own CPU generator seeded with seeds[b]."""
    rows = [torch.randn(shape, generator=torch.Generator().manual_seed(s), dtype=torch.float32) for s in seeds]
    return torch.stack(rows).to(device=like.device, dtype=like.dtype)


SIGMA_SALT = 0x51C3A  # xor-ed into the per-sample seeds of a random sigma-point selection at inference
RANDOM_HEURISTICS = ("random_pairs", "mean_random_pairs", "random")


def inference_lambda(cfg: ModelConfig) -> float:
    """The UT lambda of the prior sigma points decoded at inference: `inference.sigma_spread` s gives s^2 - D; 0 (the
    default) the training `sampling.sigma_lambda`."""
    spread = cfg.inference.sigma_spread
    return cfg.sampling.sigma_lambda if spread == 0.0 else spread * spread - cfg.latent.dim


def infer_sigma(cfg: ModelConfig, dist: LatentDist, seeds: list[int]) -> torch.Tensor:
    """Sigma points (B, C, K, D) with `sampling.infer_heuristic` at the inference spread (`inference_lambda`); a
    random heuristic draws per sample from its seed."""
    s, lam = cfg.sampling, inference_lambda(cfg)
    if s.infer_heuristic not in RANDOM_HEURISTICS:
        return sample_sigma(dist.mu, dist.std, s.num_samples, s.infer_heuristic, lam)
    rows = [
        sample_sigma(dist.mu[b : b + 1], dist.std[b : b + 1], s.num_samples, s.infer_heuristic, lam,
                     torch.Generator().manual_seed(seed ^ SIGMA_SALT))
        for b, seed in enumerate(seeds)
    ]
    return torch.cat(rows)


def infer_latents(cfg: ModelConfig, dist: LatentDist, seeds: list[int]) -> torch.Tensor:
    """Deterministic per-sample latents (B, C, K, D) for the inference path."""
    s = cfg.sampling
    if s.method == "sigma":
        return infer_sigma(cfg, dist, seeds)
    B, C, D = dist.mu.shape
    eps = per_sample_normal(seeds, (C, s.num_samples, D), dist.mu)  # (B, C, K, D)
    return dist.mu[:, :, None] + eps * dist.std[:, :, None]


def sample_conditional(mixture, seeds: list[int], n: int) -> torch.Tensor:
    """n draws (B, n, D) from a batched GaussianMixture (B, C, D), sample b from its own generator."""
    weights = mixture.weights.detach().cpu().double()  # (B, C)
    means, tril = mixture.means, mixture.scale_tril  # (B, C, D), (B, C, D, D)
    B, C, D = means.shape
    comps, eps = [], []
    for b, seed in enumerate(seeds):
        g = torch.Generator().manual_seed(seed)
        comps.append(torch.multinomial(weights[b], n, replacement=True, generator=g))
        eps.append(torch.randn((n, D), generator=g, dtype=torch.float64))
    comp = torch.stack(comps).to(means.device)  # (B, n)
    noise = torch.stack(eps).to(device=means.device, dtype=means.dtype)  # (B, n, D)
    mu = means.gather(1, comp[..., None].expand(B, n, D))
    L = tril.expand(B, C, D, D).gather(1, comp[..., None, None].expand(B, n, D, D))
    return mu + (L @ noise[..., None])[..., 0]


def cast_batch(batch: TrajectoryBatch, dtype: torch.dtype) -> TrajectoryBatch:
    """The batch with every float32 field in `dtype` (float64 origins, ints and masks unchanged)."""
    if dtype == torch.float32:
        return batch
    changed = {
        f.name: getattr(batch, f.name).to(dtype)
        for f in dataclasses.fields(batch)
        if f.name != "meta" and getattr(batch, f.name).dtype == torch.float32
    }
    return dataclasses.replace(batch, **changed)


def quantize(x: torch.Tensor, quantum: float) -> torch.Tensor:
    """Round float64 values to a grid so that last-bit differences (batch-dependent kernels) vanish."""
    return torch.round(x / quantum) * quantum if x.dtype == torch.float64 else x


def _raw_modes(cfg: ModelConfig, xy: torch.Tensor, yaw: torch.Tensor) -> ModePrediction:
    B, K, T, _ = xy.shape
    var = cfg.inference.raw_sigma_m**2
    cov = torch.eye(2, dtype=xy.dtype, device=xy.device).expand(B, K, T, 2, 2) * var
    prob = torch.full((B, K), 1.0 / K, dtype=xy.dtype, device=xy.device)
    return ModePrediction(xy, yaw, cov.contiguous(), prob, method="raw")


def _mode_yaw(xy: torch.Tensor) -> torch.Tensor:
    """Heading of a mode trajectory (B, M, T, 2) from its displacements (first step from the origin)."""
    prev = torch.cat([torch.zeros_like(xy[:, :, :1]), xy[:, :, :-1]], 2)
    d = xy - prev
    return torch.atan2(d[..., 1], d[..., 0])


def _cluster_modes(cfg: ModelConfig, xy: torch.Tensor, method: str) -> ModePrediction:
    res = cluster_trajectories(xy, cfg.inference.num_modes, None, min_var_m2=cfg.inference.cluster_min_var_m2)
    return ModePrediction(res.centroids, _mode_yaw(res.centroids), res.cov, res.weights, method=method)


def _gmm_modes(cfg: ModelConfig, xy: torch.Tensor, dist: LatentDist) -> ModePrediction:
    centroid, cov = component_moments(xy, cfg.loss.gmm_min_var_m2)  # (B, C, T, 2), (B, C, T, 2, 2)
    return ModePrediction(centroid, _mode_yaw(centroid), cov, dist.log_w.exp(), method="gmm")


def _cxp_conditional(cfg: ModelConfig, dist: LatentDist, mixture, seeds: list[int]):
    """The joint mixture conditioned on the chosen prior point (B batch): a GaussianMixture (B, C, D), float64."""
    from model.expost import condition_gmm, select_condition_point

    prior_pts = quantize(infer_latents(cfg, dist, seeds)[:, 0], LATENT_QUANTUM)  # (B, K, D)
    points = prior_pts.to(mixture.means.dtype)
    cut = select_condition_point(mixture, points, mode=cfg.inference.cxp_cut)  # (B, D)
    return condition_gmm(mixture, cut, cond_dims="last")


def _cxp_latents(cfg: ModelConfig, dist: LatentDist, mixture, seeds: list[int]) -> torch.Tensor:
    conditional = _cxp_conditional(cfg, dist, mixture, seeds)
    z = sample_conditional(conditional, [s ^ 0x5A5A5A5A for s in seeds], cfg.inference.cxp_samples)
    return z.to(device=dist.mu.device, dtype=dist.mu.dtype)


@torch.no_grad()
def cxp_component_modes(
    model: TrajectoryCVAE, batch: TrajectoryBatch, mixture, components_per_chunk: int = 8
) -> ModePrediction:
    """The conditional mixture as C weighted modes, for its mixture-NLL (paper Sec. IV: "via the conditional mixture
    weights and component mean sigma trajectories"; reference section 3, NLL approximation).

    Per conditional component c: its 2D+1 sigma points (conditional mean, Cholesky factor of the conditional
    covariance, `sampling.sigma_lambda`) are decoded; the mode is their mean trajectory, its covariance the diagonal
    of the per-step, per-axis unbiased std (as the authors) clamped to `loss.std_clamp_m`; its weight the
    conditional weight w_c|z. Deterministic (no random draw). Decodes C (2D+1) trajectories per sample, in chunks of
    `components_per_chunk` components.
    """
    from model.sampling import sigma_points

    cfg = model.cfg
    if cfg.inference.method != "cxp" or mixture is None:
        raise ValueError(f"model {cfg.name}: the CXP mixture-NLL needs a CXP model and its fitted mixture")
    model.check_batch(batch)
    batch = cast_batch(batch, next(model.parameters()).dtype)
    cond = model.condition(batch)
    dist = model.prior(cond)
    conditional = _cxp_conditional(cfg, dist, mixture, sample_seeds(batch))
    B, C, D = conditional.means.shape
    pts = sigma_points(conditional.means, conditional.scale_tril, cfg.sampling.sigma_lambda)  # (B, C, 2D+1, D)
    pts = pts.to(device=dist.mu.device, dtype=dist.mu.dtype)
    lo, hi = cfg.loss.std_clamp_m
    means, stds = [], []
    for c0 in range(0, C, components_per_chunk):
        chunk = pts[:, c0 : c0 + components_per_chunk]  # (B, c, S, D)
        c, S = chunk.shape[1], chunk.shape[2]
        xy, _ = model.decode(cond, chunk.reshape(B, c * S, D), batch)
        xy = quantize(xy.view(B, c, S, *xy.shape[2:]), QUANTUM_M)  # (B, c, S, T, 2)
        means.append(xy.mean(2))
        stds.append(xy.std(2, unbiased=True).clamp(lo, hi))
    mean, std = torch.cat(means, 1), torch.cat(stds, 1)  # (B, C, T, 2)
    cov = torch.diag_embed(std.pow(2))  # (B, C, T, 2, 2)
    prob = conditional.log_weights.exp().to(device=mean.device, dtype=mean.dtype)
    return ModePrediction(mean, _mode_yaw(mean), cov, prob, method="cxp_components")


@torch.no_grad()
def predict_modes(
    model: TrajectoryCVAE, batch: TrajectoryBatch, mixture=None, path: str = "prior", method: str | None = None
) -> ModePrediction:
    """Modes for `batch` from the prior (serving) or the posterior ("posterior", needs fut_* filled).

    `method` overrides the config's inference method (e.g. "clusters" for a CXP model before its mixture is fitted).
    """
    cfg = model.cfg
    model.check_batch(batch)
    batch = cast_batch(batch, next(model.parameters()).dtype)
    cond = model.condition(batch)
    if path == "posterior":
        if not bool(batch.fut_mask.any(-1).all()):
            raise ValueError("reconstruct: every sample needs a ground-truth future (fut_mask all False for some)")
        dist = model.posterior(cond, batch)
    else:
        dist = model.prior(cond)
    seeds = sample_seeds(batch)
    method = method or cfg.inference.method
    if method == "cxp" and path == "prior":
        if mixture is None:
            raise ValueError(f"model {cfg.name} uses CXP inference but no fitted mixture was given (run fit-mixture)")
        z = _cxp_latents(cfg, dist, mixture, seeds)  # (B, n, D)
    else:
        z4 = infer_latents(cfg, dist, seeds)  # (B, C, K, D)
        z = z4.reshape(z4.shape[0], -1, z4.shape[-1])
    xy, yaw = model.decode(cond, z, batch)  # (B, S, T, 2)
    # the output stage (k-means, moments) runs in float64 whatever the network's precision: batched products of
    # float32 pick kernels by the size of the whole batch, float64 ones' last bits are rounded away here
    xy, yaw = quantize(xy.double(), QUANTUM_M), quantize(yaw.double(), QUANTUM_M)
    if method == "raw":
        return _raw_modes(cfg, xy, yaw)
    if method in ("clusters", "cxp"):
        modes = _cluster_modes(cfg, xy, "cxp+clusters" if method == "cxp" and path == "prior" else "clusters")
    elif method == "gmm":
        B, S, T, _ = xy.shape
        C = dist.components
        modes = _gmm_modes(cfg, xy.view(B, C, S // C, T, 2), dist)
    else:
        raise ValueError(f"inference.method must be raw, clusters, cxp or gmm; got {method!r}")
    return finish_modes(modes, cfg.inference)


def finish_modes(modes: ModePrediction, inference: InferenceConfig) -> ModePrediction:
    """The output stage after the method: modes within `inference.merge_radius_m` of each other merged
    (model.trajectory.mode_merge; 0 = off, the paper's modes), then the weights tempered by the fitted
    `inference.weight_temperature` (model.trajectory.calibration; 1 = the paper's weights)."""
    return tempered(merge_close_modes(modes, inference.merge_radius_m), inference.weight_temperature)


@torch.no_grad()
def latent_pairs(model: TrajectoryCVAE, batch: TrajectoryBatch, generator: torch.Generator) -> torch.Tensor:
    """[posterior; prior] latent pairs (B*K, 2D) for the CXP fit (reference section 3).

    Both are sampled the way the model samples in training (sigma points or random draws) and paired by
    `model.expost.pair_latents` with `inference.cxp_pairing` (default "independent": a random permutation per sample,
    the product coupling that keeps the posterior's spread in the conditional; "permutations": the authors' best of
    `inference.cxp_permutations` random permutations; "index": point k with point k, which collapses the spread).
    """
    from model.expost import cxp_pairs

    cond = model.condition(batch)
    post = model.posterior(cond, batch)
    prior = model.prior(cond)
    zq = model.sample_train(post, generator)[:, 0]  # (B, K, D)
    zp = model.sample_train(prior, generator)[:, 0]
    inf = model.cfg.inference
    return cxp_pairs(zq, zp, generator, pairing=inf.cxp_pairing, n_permutations=inf.cxp_permutations)
