"""Constant-velocity baseline with the predictor interface, evaluated by the same code as the models.

The velocity is the target's last history displacement divided by dt (agent frame, so the direction of travel
need not be the yaw); one mode with probability 1 and an isotropic covariance growing linearly with the horizon,
sigma(t) = sigma0_m + growth_mps * t (defaults 0.2 m and 0.8 m/s: a fixed, stated choice, not fitted).
"""

from __future__ import annotations

from typing import Any

import torch

from model.data.batch import SampleConfig, TrajectoryBatch
from model.types import ModePrediction


class ConstantVelocityPredictor:
    def __init__(self, cfg: SampleConfig | None = None, sigma0_m: float = 0.2, growth_mps: float = 0.8) -> None:
        self.cfg = cfg or SampleConfig()
        self.sigma0_m, self.growth_mps = sigma0_m, growth_mps
        self.device = torch.device("cpu")

    @property
    def sample_config(self) -> SampleConfig:
        return self.cfg

    @property
    def info(self) -> dict[str, Any]:
        return {"name": "constant_velocity", "variant": "constant_velocity", "inference": "baseline", "num_modes": 1}

    @torch.no_grad()
    def predict(self, batch: TrajectoryBatch) -> ModePrediction:
        dt, F = self.cfg.dt_s, batch.fut_xy.shape[1]
        both = batch.hist_mask[:, -1] & batch.hist_mask[:, -2]
        vel = (batch.hist_xy[:, -1] - batch.hist_xy[:, -2]) / dt  # (B, 2) m/s
        fallback = torch.stack([batch.speed, torch.zeros_like(batch.speed)], -1)  # along the heading
        vel = torch.where(both[:, None], vel, fallback)
        t = dt * torch.arange(1, F + 1, dtype=vel.dtype)  # (T,)
        xy = batch.hist_xy[:, -1, None] + vel[:, None] * t[None, :, None]  # (B, T, 2)
        yaw = torch.atan2(vel[:, 1], vel[:, 0])[:, None].expand(-1, F)
        var = (self.sigma0_m + self.growth_mps * t) ** 2  # (T,)
        cov = torch.eye(2, dtype=vel.dtype) * var[:, None, None]  # (T, 2, 2)
        B = xy.shape[0]
        return ModePrediction(
            xy[:, None], yaw[:, None].contiguous(), cov.expand(B, 1, F, 2, 2).contiguous(),
            torch.ones(B, 1, dtype=vel.dtype), method="constant_velocity",
        )
