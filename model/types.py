"""Typed values shared by the models and the service (the serving boundary's vocabulary).

Shape glossary (used in comments across the project): B batch, K latent samples, M output modes,
T (=F) future steps, D latent dimension, C mixture components, N neighbours, P map segments, L points.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch


@dataclass
class ModePrediction:
    """M weighted modes per target, in the target's agent-centric t0 frame (metres, radians).

    xy:   (B, M, T, 2) positions at t0 + dt*(k+1)
    yaw:  (B, M, T) heading relative to the t0 yaw, rad
    cov:  (B, M, T, 2, 2) positional covariance per step, m^2 (symmetric positive definite)
    prob: (B, M) mode probabilities, each row sums to 1
    """

    xy: torch.Tensor
    yaw: torch.Tensor
    cov: torch.Tensor
    prob: torch.Tensor
    method: str = ""

    def to(self, device: torch.device | str) -> ModePrediction:
        moved = {f.name: getattr(self, f.name).to(device) for f in fields(self) if f.name != "method"}
        return ModePrediction(**moved, method=self.method)


@dataclass
class AgentFuture:
    """Ground-truth future of one target in the world frame (F future frames of the sample config)."""

    xy_m: np.ndarray  # (F, 2)
    yaw_rad: np.ndarray  # (F,)
    mask: np.ndarray  # (F,) bool


@dataclass
class AgentModes:
    """One target's weighted modes in the world (scene) frame, numpy float64 (M modes, T future steps)."""

    agent_id: str
    prob: np.ndarray  # (M,) sums to 1, sorted decreasing
    xy_m: np.ndarray  # (M, T, 2) world
    yaw_rad: np.ndarray  # (M, T) world
    cov_m2: np.ndarray  # (M, T, 2, 2) world
    metrics: dict[str, float] | None = None  # Reconstruct: min_ade_m, min_fde_m, nll
