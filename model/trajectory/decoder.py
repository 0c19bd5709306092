"""Decoders from (conditioning, latent) to future trajectories; all K latents of a batch decode in one call.

- `ActionDecoder` (reference-implementation.md section 6.4): an input MLP (Linear -> LayerNorm -> Tanh, twice, then
  Linear), a GRU looped on its own output (hidden state carried), and a linear layer to T x (acceleration, steering)
  bounded by tanh and scaled by the INTERACTION limits (18.455 m/s^2, pi/4 rad). The actions are unrolled by the
  kinematic bicycle model (model.kinematics.rollout, dt = 0.1 s) from the target's current speed and length.
- `VelocityDecoder`: the same trunk predicting T planar velocities (tanh-bounded by max_speed_mps per axis) that are
  integrated directly (explicit Euler); for pedestrians and agents without a bicycle model. Yaw = velocity heading.
Both return `Decoded(xy (R, T, 2), yaw (R, T))` for R = B*K rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from model.kinematics import MAX_ACCEL_MPS2, MAX_STEER_RAD, rollout, rollout_parallel
from model.row_invariant import MIN_ROWS, pad_rows
from model.trajectory.config import DecoderConfig


@dataclass
class Decoded:
    xy: torch.Tensor  # (R, T, 2) m
    yaw: torch.Tensor  # (R, T) rad


def gru_step(gru: nn.GRU, x: torch.Tensor, hidden: torch.Tensor | None) -> torch.Tensor:
    """One time step of the stacked `gru` on x (R, g) from `hidden` (layers, R, g), None meaning zeros -> the new
    hidden state (layers, R, g); the top layer's output is its last row.

    nn.GRU's maths on its own parameters, in ATen's order (gates r, z, n; h' = (h - n) z + n), as plain products
    that autocast can lower (nn.GRU's fused CPU kernel stays float32 under autocast). A zero state skips its
    product: W_hh 0 + b_hh is b_hh exactly, so the first loop costs the input products only.
    """
    out = []
    for layer in range(gru.num_layers):
        w_ih, w_hh = getattr(gru, f"weight_ih_l{layer}"), getattr(gru, f"weight_hh_l{layer}")
        b_ih, b_hh = getattr(gru, f"bias_ih_l{layer}"), getattr(gru, f"bias_hh_l{layer}")
        i_r, i_z, i_n = F.linear(x, w_ih, b_ih).chunk(3, -1)
        h = None if hidden is None else hidden[layer]
        h_r, h_z, h_n = (b_hh.to(i_r.dtype) if h is None else F.linear(h, w_hh, b_hh)).chunk(3, -1)
        r, z = torch.sigmoid(h_r + i_r), torch.sigmoid(h_z + i_z)
        n = torch.tanh(i_n + h_n * r)
        x = n - n * z if h is None else (h.to(n.dtype) - n) * z + n  # (0 - n) z + n is n - n z exactly
        out.append(x)
    return torch.stack(out)


class _Trunk(nn.Module):
    """Input MLP + looping GRU -> (R, T * 2) raw outputs in (-1, 1)."""

    def __init__(self, in_dim: int, cfg: DecoderConfig, future_frames: int) -> None:
        super().__init__()
        h1, h2 = cfg.hidden
        g = cfg.gru_hidden
        self.input = nn.Sequential(
            nn.Linear(in_dim, h1, bias=False), nn.LayerNorm(h1), nn.Tanh(),
            nn.Linear(h1, h2, bias=False), nn.LayerNorm(h2), nn.Tanh(),
            nn.Linear(h2, g),
        )
        self.gru = nn.GRU(g, g, num_layers=cfg.gru_layers, batch_first=True)
        self.loop_lin = nn.Linear(g, g)
        self.out = nn.Linear(g, future_frames * 2)
        self.loops = cfg.gru_loops
        self.future_frames = future_frames
        self.fast = False  # True: the GRU as plain products (gru_step: same maths, same parameters)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (R, in) -> (R, T, 2)
        R = x.shape[0]
        # rows are independent: padding gives few-row batches the kernels of many rows, and a multiple of 8 rows
        # keeps the (rows, T * 2) tanh free of a scalar tail (its last elements would depend on the batch)
        x = self.input(pad_rows(x, max(MIN_ROWS, -(-R // 8) * 8)))
        hidden = None
        for _ in range(self.loops):
            if self.fast:
                hidden = gru_step(self.gru, x, hidden)
                x = self.loop_lin(hidden[-1])
            else:
                out, hidden = self.gru(x[:, None], hidden)
                x = self.loop_lin(out[:, 0])
        return torch.tanh(self.out(x))[:R].view(-1, self.future_frames, 2)


class ActionDecoder(nn.Module):
    def __init__(self, in_dim: int, cfg: DecoderConfig, future_frames: int, dt_s: float) -> None:
        super().__init__()
        self.trunk = _Trunk(in_dim, cfg, future_frames)
        self.register_buffer("scale", torch.tensor([MAX_ACCEL_MPS2, MAX_STEER_RAD]), persistent=False)
        self.dt_s = dt_s
        self.fast = False  # True: the loop-free unroll (model.kinematics.rollout_parallel, same recursion)

    def forward(self, x: torch.Tensor, speed_mps: torch.Tensor, length_m: torch.Tensor) -> Decoded:
        """x (R, in), speed_mps (R,), length_m (R,) -> trajectories unrolled by the bicycle model."""
        actions = self.trunk(x).to(x.dtype) * self.scale  # (R, T, 2); .to: a lowered trunk's output back to x's
        unroll = rollout_parallel if self.fast else rollout
        xy, yaw, _ = unroll(actions, speed_mps, length_m, self.dt_s)
        return Decoded(xy, yaw)


class VelocityDecoder(nn.Module):
    def __init__(self, in_dim: int, cfg: DecoderConfig, future_frames: int, dt_s: float) -> None:
        super().__init__()
        self.trunk = _Trunk(in_dim, cfg, future_frames)
        self.max_speed_mps = cfg.max_speed_mps
        self.dt_s = dt_s

    def forward(self, x: torch.Tensor, speed_mps: torch.Tensor, length_m: torch.Tensor) -> Decoded:
        vel = self.trunk(x).to(x.dtype) * self.max_speed_mps  # (R, T, 2) m/s in the t0 frame
        xy = torch.cumsum(vel * self.dt_s, dim=1)
        yaw = torch.atan2(vel[..., 1], vel[..., 0])
        return Decoded(xy, yaw)


def make_decoder(in_dim: int, cfg: DecoderConfig, future_frames: int, dt_s: float) -> nn.Module:
    if cfg.kind == "bicycle":
        return ActionDecoder(in_dim, cfg, future_frames, dt_s)
    if cfg.kind == "velocity":
        return VelocityDecoder(in_dim, cfg, future_frames, dt_s)
    raise ValueError(f"decoder.kind must be 'bicycle' or 'velocity', got {cfg.kind!r}")
