"""Latent heads: Gaussian (mean and log-variance of a D-dim diagonal Gaussian) and GMM (C Gaussians + weights).

Both take the conditioning vector (prior: [context, past actions]; posterior: plus the GT future feature) through a
BN MLP [128, 128] with ReLU (paper, "Implementation"), then separate linear layers for mean and log-variance.
The GMM head has C separate Gaussian heads (as the authors) and a weight head that sees, per component,
[mean_c, std_c, conditioning] through its own BN MLP and a Linear(., 1); a softmax over components gives the weights.
Every head returns a `LatentDist` with a component axis (C = 1 for the Gaussian head).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from model.trajectory.blocks import BNMLP


@dataclass
class LatentDist:
    """A diagonal Gaussian mixture per sample: mu, logvar (B, C, D), log_w (B, C) (log-softmax)."""

    mu: torch.Tensor
    logvar: torch.Tensor
    log_w: torch.Tensor

    @property
    def std(self) -> torch.Tensor:  # (B, C, D)
        return torch.exp(0.5 * self.logvar)

    @property
    def components(self) -> int:
        return int(self.mu.shape[1])


class GaussianHead(nn.Module):
    def __init__(self, in_dim: int, hidden: tuple[int, ...], latent_dim: int) -> None:
        super().__init__()
        self.mlp = BNMLP(in_dim, hidden)
        self.mu = nn.Linear(self.mlp.out_dim, latent_dim)
        self.logvar = nn.Linear(self.mlp.out_dim, latent_dim)

    def params(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # (B, in) -> 2 x (B, D)
        h = self.mlp(cond)
        return self.mu(h), self.logvar(h)

    def forward(self, cond: torch.Tensor) -> LatentDist:
        mu, logvar = self.params(cond)
        return LatentDist(mu[:, None], logvar[:, None], mu.new_zeros(mu.shape[0], 1))


class GMMHead(nn.Module):
    def __init__(self, in_dim: int, hidden: tuple[int, ...], latent_dim: int, components: int) -> None:
        super().__init__()
        self.comps = nn.ModuleList([GaussianHead(in_dim, hidden, latent_dim) for _ in range(components)])
        self.weight = BNMLP(2 * latent_dim + in_dim, hidden, 1)

    def forward(self, cond: torch.Tensor) -> LatentDist:
        params = [head.params(cond) for head in self.comps]
        mu = torch.stack([p[0] for p in params], 1)  # (B, C, D)
        logvar = torch.stack([p[1] for p in params], 1)  # (B, C, D)
        B, C, _ = mu.shape
        rows = torch.cat([mu, torch.exp(0.5 * logvar), cond[:, None].expand(B, C, -1)], -1)  # (B, C, 2D + in)
        logits = self.weight(rows.reshape(B * C, -1)).view(B, C)
        return LatentDist(mu, logvar, logits.log_softmax(-1))


def make_head(in_dim: int, hidden: tuple[int, ...], latent_dim: int, kind: str, components: int) -> nn.Module:
    if kind == "gaussian":
        return GaussianHead(in_dim, hidden, latent_dim)
    if kind == "gmm":
        return GMMHead(in_dim, hidden, latent_dim, components)
    raise ValueError(f"latent.kind must be 'gaussian' or 'gmm', got {kind!r}")
