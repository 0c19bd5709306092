"""Conditional image VAE (CVAE, random sampling) and CUAE (unscented sigma points) with their training loss.

Paper Sec. IV-C: "for all models, we use four samples (or random sigmas) in training".
    CVAE  K random reparameterised posterior draws; REC = mean over the K per-sample MSEs ("REC-samples").
    CUAE  K distinct sigma points drawn at random out of the 2D+1 (core heuristic "random", the authors' `random`);
          REC = MSE of the mean of the K decoded images ("REC-dist", the UAE's sigma_recon), or REC-samples.
Latent regulariser, weight `beta` (UAE kld_weight 0.00025):
    "kl"         KL(q(z|x,y) || p(z|x)) summed over D (closed form, both diagonal), averaged over the batch;
    "frobenius"  the UAE's Wasserstein-like term, made conditional by measuring against the prior instead of N(0, I):
                 ||diag(sigma_q) - diag(sigma_p) + 1e-6 * ones||_F + ||mu_q - mu_p||_2 (both unsquared, the 1e-6 on
                 every matrix entry, as the UAE code).
MSE is averaged over pixels and batch (F.mse_loss), as the UAE.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from model.distributions import kl_diag_gaussians
from model.image.networks import AttributePrior, Decoder, NetConfig, PosteriorEncoder
from model.sampling import sample_random, sample_sigma

SAMPLING = ("random", "unscented")
REGULARISERS = ("kl", "frobenius")
RECONSTRUCTION = ("samples", "dist")


@dataclass
class CVAEConfig:
    net: NetConfig = field(default_factory=NetConfig)
    sampling: str = "random"  # "random" (CVAE) | "unscented" (CUAE)
    num_samples: int = 4  # K latent samples / sigma points per image in training
    heuristic: str = "random"  # sigma-point selection for the CUAE (model.sampling HEURISTICS)
    lam: float = 1e-3  # UT lambda (authors' code)
    regulariser: str = "kl"
    beta: float = 0.00025
    reconstruction: str = ""  # "" -> "samples" for random, "dist" for unscented

    def __post_init__(self) -> None:
        if isinstance(self.net, dict):
            self.net = NetConfig(**self.net)
        if self.sampling not in SAMPLING:
            raise ValueError(f"sampling must be one of {SAMPLING}; got {self.sampling!r}")
        if self.regulariser not in REGULARISERS:
            raise ValueError(f"regulariser must be one of {REGULARISERS}; got {self.regulariser!r}")
        if not self.reconstruction:
            self.reconstruction = "dist" if self.sampling == "unscented" else "samples"
        if self.reconstruction not in RECONSTRUCTION:
            raise ValueError(f"reconstruction must be one of {RECONSTRUCTION}; got {self.reconstruction!r}")
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1; got {self.num_samples}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CVAEConfig:
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown model config keys {unknown}")
        return cls(**d)


def std_of(logvar: torch.Tensor) -> torch.Tensor:
    return torch.exp(0.5 * logvar)


def frobenius_regulariser(
    mu_q: torch.Tensor, logvar_q: torch.Tensor, mu_p: torch.Tensor, logvar_p: torch.Tensor
) -> torch.Tensor:
    """(B,) ||diag(s_q) - diag(s_p) + 1e-6 * 1||_F + ||mu_q - mu_p||_2 (the UAE's term, conditional form)."""
    D = mu_q.shape[-1]
    diag = std_of(logvar_q) - std_of(logvar_p) + 1e-6  # (B, D)
    off_diag = (D * D - D) * 1e-12  # the 1e-6 added to every off-diagonal entry
    frob = torch.sqrt((diag**2).sum(-1) + off_diag)
    return frob + torch.linalg.vector_norm(mu_q - mu_p, dim=-1)


class ConditionalImageVAE(nn.Module):
    """Posterior encoder, attribute prior and decoder; `latent_samples` draws as configured."""

    def __init__(self, cfg: CVAEConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = PosteriorEncoder(cfg.net)
        self.prior = AttributePrior(cfg.net)
        self.decoder = Decoder(cfg.net)

    @property
    def latent_dim(self) -> int:
        return self.cfg.net.latent_dim

    def posterior(self, images: torch.Tensor, attrs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(images, attrs)

    def prior_params(self, attrs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.prior(attrs)

    def decode(self, z: torch.Tensor, attrs: torch.Tensor) -> torch.Tensor:
        """z (..., D), attrs (..., 40) with matching leading dims -> (..., 3, 64, 64)."""
        lead = z.shape[:-1]
        out = self.decoder(z.reshape(-1, z.shape[-1]), attrs.reshape(-1, attrs.shape[-1]))
        return out.view(*lead, *out.shape[1:])

    def latent_samples(
        self, mu: torch.Tensor, logvar: torch.Tensor, K: int, generator: torch.Generator
    ) -> torch.Tensor:
        """(B, K, D): random draws (CVAE) or K random distinct sigma points (CUAE), differentiable."""
        std = std_of(logvar)
        if self.cfg.sampling == "random":
            return sample_random(mu, std, K, generator)
        return sample_sigma(mu, std, K, self.cfg.heuristic, lam=self.cfg.lam, generator=generator)

    def loss(
        self, images: torch.Tensor, attrs: torch.Tensor, generator: torch.Generator
    ) -> dict[str, torch.Tensor]:
        """Training loss on a batch: images (B,3,64,64) [0,1], attrs (B,40) {0,1}. Returns loss, rec, reg."""
        mu_q, logvar_q = self.posterior(images, attrs)
        mu_p, logvar_p = self.prior_params(attrs)
        K = self.cfg.num_samples
        z = self.latent_samples(mu_q, logvar_q, K, generator)  # (B, K, D)
        recon = self.decode(z, attrs.unsqueeze(1).expand(-1, K, -1))  # (B, K, 3, 64, 64)
        if self.cfg.reconstruction == "dist":
            rec = F.mse_loss(recon.mean(dim=1), images)
        else:
            rec = F.mse_loss(recon, images.unsqueeze(1).expand_as(recon))
        if self.cfg.regulariser == "kl":
            reg = kl_diag_gaussians(mu_q, logvar_q, mu_p, logvar_p).mean()
        else:
            reg = frobenius_regulariser(mu_q, logvar_q, mu_p, logvar_p).mean()
        loss = rec + self.cfg.beta * reg
        if not math.isfinite(float(loss.detach())):
            raise FloatingPointError(f"non-finite training loss (rec={float(rec)}, reg={float(reg)})")
        return {"loss": loss, "rec": rec.detach(), "reg": reg.detach()}
