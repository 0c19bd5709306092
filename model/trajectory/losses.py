"""Training losses of the CVAE family (paper Eqs. 1-8; reference-implementation.md section 2).

All reconstruction terms are trajectory-wise NLLs summed over the valid future steps (fut_mask) and x/y:
- REC-samples (CVAE, Eq. 3): mean over the K posterior samples of -log N(y_k; y, sigma I), sigma = 1 m.
- REC-dist (CUAE, Eq. 5): -log N(mean_k y_k; y, sigma I) of the uniform mean of the decoded sigma points.
- clusters (the "+clusters" rows, as the authors): the K posterior samples are k-means-clustered into M (labels
  without gradient, deterministic farthest-point init); each cluster centroid is scored with its own per-axis
  member std (unbiased, clamped to [0.1, 10] m); reduced by the mean over non-empty clusters ("clusters_mean",
  CVAE) or the minimum ("clusters_wta", CUAE).
- GMM (Eqs. 7-8): the K decoded samples of each posterior component give a centroid and per-step 2x2 covariance
  (population covariance + gmm_min_var_m2 * I); REC = rec_weight * mean-over-steps NLL of the winner component
  (closest centroid) + a one-hot term; KL = sum over components (paper) or the winner only (code, `gmm_component_kl`)
  of KL(post_c || prior_c) + KL(w_post || w_prior) (w_post detached in the authors' code: `gmm_weight_kl_detach`).
  One-hot term (`gmm_onehot_kl`, one-hot and weights screened as w + 1e-6 (1/C - w)): "weights_to_onehot"
  KL(w_post || onehot) (default; about 11 nats at uniform weights, log(1e-6/C) = -15.6 per empty class),
  "onehot_to_weights" (the authors' F.kl_div(log w, onehot) averaged over the C components:
  -(1/C) log w_winner up to the screening) or "none".
KL for Gaussian latents: beta * KL(q || p), beta = 0.001. Everything is averaged over the batch.
"""

from __future__ import annotations

import math

import torch

from model.clustering import kmeans
from model.distributions import (
    categorical_kl,
    gaussian_nll_2d,
    gmm_kl_terms,
    kl_diag_gaussians,
    winner_component,
)
from model.trajectory.config import ModelConfig
from model.trajectory.cvae import TrainOutputs

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def trajectory_nll(pred: torch.Tensor, gt: torch.Tensor, std: torch.Tensor | float, mask: torch.Tensor) -> torch.Tensor:
    """Sum over valid steps and x/y of -log N(pred; gt, std^2) per trajectory.

    pred (B, ..., T, 2), gt (B, T, 2), std broadcastable to pred (or a float), mask (B, T) -> (B, ...).
    """
    extra = pred.dim() - gt.dim()
    gt_b = gt.view(gt.shape[0], *([1] * extra), *gt.shape[1:])
    m = mask.view(mask.shape[0], *([1] * extra), mask.shape[1]).to(pred.dtype)
    std_t = torch.as_tensor(std, dtype=pred.dtype, device=pred.device)
    per_axis = 0.5 * ((pred - gt_b) / std_t).pow(2) + torch.log(std_t) + HALF_LOG_2PI  # (B, ..., T, 2)
    return (per_axis.sum(-1) * m).sum(-1)


def cluster_moments(
    xy: torch.Tensor, labels: torch.Tensor, M: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Differentiable member means, unbiased per-axis stds and counts of labelled samples.

    xy (B, K, T, 2), labels (B, K) -> centroids (B, M, T, 2), std (B, M, T, 2), counts (B, M).
    A singleton's std is 0 (the clamp in the loss lifts it); sqrt(var + 1e-12) keeps its gradient finite.
    """
    B, K, T, _ = xy.shape
    onehot = torch.nn.functional.one_hot(labels, M).to(xy.dtype)  # (B, K, M)
    counts = onehot.sum(1)  # (B, M)
    flat = xy.reshape(B, K, T * 2)
    mean = (onehot.transpose(1, 2) @ flat) / counts.clamp_min(1.0)[..., None]  # (B, M, T*2)
    member_mean = mean.gather(1, labels[..., None].expand(B, K, T * 2))  # (B, K, T*2)
    sq = (flat - member_mean).pow(2)
    var = (onehot.transpose(1, 2) @ sq) / (counts - 1.0).clamp_min(1.0)[..., None]
    std = torch.sqrt(var + 1e-12)
    return mean.view(B, M, T, 2), std.view(B, M, T, 2), counts


def component_moments(xy: torch.Tensor, min_var_m2: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Centroid and per-step 2x2 covariance of K samples per component.

    xy (B, C, K, T, 2) -> centroids (B, C, T, 2), cov (B, C, T, 2, 2) = population cov + min_var_m2 * I.
    """
    centroid = xy.mean(2)
    dev = xy - centroid[:, :, None]
    cov = (dev[..., :, None] * dev[..., None, :]).mean(2)  # (B, C, T, 2, 2)
    eye = torch.eye(2, dtype=xy.dtype, device=xy.device)
    return centroid, cov + min_var_m2 * eye


def _rec_clusters(cfg: ModelConfig, xy: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    M = cfg.inference.num_modes
    B, K, T, _ = xy.shape
    feats = xy.detach()[:, :, ::3].reshape(B, K, -1)
    labels = kmeans(feats, M, None, init="farthest").labels
    centroids, std, counts = cluster_moments(xy, labels, M)
    lo, hi = cfg.loss.std_clamp_m
    nll = trajectory_nll(centroids, gt, std.clamp(lo, hi), mask)  # (B, M)
    present = counts > 0
    if cfg.loss.rec == "clusters_wta":
        return nll.masked_fill(~present, float("inf")).min(-1).values
    return (nll * present).sum(-1) / present.sum(-1).clamp_min(1)


def gaussian_losses(
    cfg: ModelConfig, out: TrainOutputs, gt: torch.Tensor, mask: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Per-sample (B,) REC and KL terms for Gaussian latents."""
    xy = out.xy[:, 0]  # (B, K, T, 2)
    rec_kind, sigma = cfg.loss.rec, cfg.loss.sigma_m
    if rec_kind == "samples":
        rec = trajectory_nll(xy, gt, sigma, mask).mean(-1)
    elif rec_kind == "dist":
        rec = trajectory_nll(xy.mean(1), gt, sigma, mask)
    elif rec_kind in ("clusters_mean", "clusters_wta"):
        rec = _rec_clusters(cfg, xy, gt, mask)
    else:
        raise ValueError(f"loss.rec {rec_kind!r} is not valid for a Gaussian latent")
    post, prior = out.posterior, out.prior
    kl = kl_diag_gaussians(post.mu[:, 0], post.logvar[:, 0], prior.mu[:, 0], prior.logvar[:, 0])
    return {"rec": cfg.loss.rec_weight * rec, "kl": cfg.loss.beta * kl, "kl_raw": kl.detach()}


ONEHOT_TERMS = ("weights_to_onehot", "onehot_to_weights", "none")
SCREEN_EPS = 1e-6


def onehot_term(kind: str, log_w: torch.Tensor, winner: torch.Tensor) -> torch.Tensor:
    """(B,) the GMM loss term that trains the posterior weights toward the winner (module docstring).

    log_w (B, C) posterior log weights (normalised), winner (B,) long.
    """
    if kind not in ONEHOT_TERMS:
        raise ValueError(f"loss.gmm_onehot_kl must be one of {ONEHOT_TERMS}; got {kind!r}")
    C = log_w.shape[-1]
    if kind == "none":
        return torch.zeros_like(log_w[:, 0])
    onehot = torch.nn.functional.one_hot(winner, C).to(log_w.dtype)
    log_target = torch.log(onehot + SCREEN_EPS * (1.0 / C - onehot))
    w = log_w.exp()
    log_w_screened = torch.log(w + SCREEN_EPS * (1.0 / C - w))
    if kind == "weights_to_onehot":
        return categorical_kl(log_w_screened, log_target)
    return categorical_kl(log_target, log_w_screened) / C


def gmm_losses(
    cfg: ModelConfig, out: TrainOutputs, gt: torch.Tensor, mask: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Per-sample (B,) GMM REC (winner NLL + one-hot weight KL) and mixture KL terms."""
    centroids, cov = component_moments(out.xy, cfg.loss.gmm_min_var_m2)  # (B, C, T, 2), (B, C, T, 2, 2)
    B, C = out.posterior.log_w.shape
    m = mask[:, None, :, None].to(gt.dtype)  # (B, 1, T, 1): unknown steps count as zero error
    gt_c = gt[:, None].expand_as(centroids)
    winner = winner_component((centroids * m + gt_c * (1 - m)).detach(), gt, cfg.loss.gmm_winner_clip_m)  # (B,)
    idx = winner.view(B, 1, 1, 1)
    mu_w = centroids.gather(1, idx.expand(B, 1, *centroids.shape[2:]))[:, 0]  # (B, T, 2)
    cov_w = cov.gather(1, idx[..., None].expand(B, 1, *cov.shape[2:]))[:, 0]  # (B, T, 2, 2)
    step = gaussian_nll_2d(mu_w - gt, cov_w)  # (B, T)
    maskf = mask.to(gt.dtype)
    nll = (step * maskf).sum(-1) / maskf.sum(-1).clamp_min(1.0)
    kl_onehot = onehot_term(cfg.loss.gmm_onehot_kl, out.posterior.log_w, winner)
    post, prior = out.posterior, out.prior
    if cfg.loss.gmm_component_kl not in ("all", "winner"):
        raise ValueError(f"loss.gmm_component_kl must be 'all' or 'winner'; got {cfg.loss.gmm_component_kl!r}")
    kl_terms = gmm_kl_terms(
        post.log_w, post.mu, post.logvar, prior.log_w, prior.mu, prior.logvar,
        winner if cfg.loss.gmm_component_kl == "winner" else None,
        detach_posterior_weights=bool(cfg.loss.gmm_weight_kl_detach),
    )
    rec = cfg.loss.rec_weight * nll + kl_onehot
    kl = cfg.loss.beta * kl_terms["kl_component"] + kl_terms["kl_weights"]
    return {"rec": rec, "kl": kl, "kl_raw": kl.detach(), "nll_winner": nll.detach(), "kl_onehot": kl_onehot.detach()}


def compute_loss(
    cfg: ModelConfig, out: TrainOutputs, gt: torch.Tensor, mask: torch.Tensor
) -> tuple[torch.Tensor, dict[str, float]]:
    """Scalar batch loss and its terms (floats, for logging). gt (B, T, 2), mask (B, T)."""
    terms = gmm_losses(cfg, out, gt, mask) if cfg.latent.kind == "gmm" else gaussian_losses(cfg, out, gt, mask)
    total = (terms["rec"] + terms["kl"]).mean()
    logs = {k: float(v.detach().mean()) for k, v in terms.items()}
    logs["loss"] = float(total.detach())
    return total, logs
