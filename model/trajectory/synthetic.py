"""Synthetic TrajectoryBatch tensors with plausible kinematics, for unit tests and smoke runs without real data.

Each target drives with a random speed and smooth random actions unrolled by the bicycle model (so fut_actions
reproduce fut_xy exactly); neighbours are shifted copies with random presence; map segments are straight lane
lines around the target. Every random draw comes from the explicit generator.
"""

from __future__ import annotations

import numpy as np
import torch

from model.data.batch import SampleConfig, TrajectoryBatch, empty_arrays
from model.kinematics import rollout


def synthetic_batch(
    B: int, generator: torch.Generator, cfg: SampleConfig | None = None, neighbours: int = 4, segments: int = 6
) -> TrajectoryBatch:
    """B samples with `neighbours` present neighbours and `segments` valid map segments each (rest padded)."""
    cfg = cfg or SampleConfig(max_neighbours=8, max_segments=12)
    H, F = cfg.history_frames, cfg.future_frames
    arr = {k: torch.from_numpy(v) for k, v in empty_arrays(cfg, B).items()}
    g = generator
    speed0 = 2.0 + 10.0 * torch.rand(B, generator=g)  # m/s, at the start of the history
    length = 4.0 + torch.rand(B, generator=g)
    mode = torch.randint(0, 3, (B,), generator=g).float() - 1.0  # turn left / straight / right
    steer = 0.04 * mode[:, None] + 0.01 * torch.randn(B, H - 1 + F, generator=g)
    accel = 0.5 * torch.randn(B, 1, generator=g).expand(B, H - 1 + F)
    actions = torch.stack([accel, steer], -1)  # (B, H-1+F, 2)
    xy, yaw, speed = rollout(actions, speed0, length, cfg.dt_s)  # states after each action
    # full track incl. the start state: (B, H+F, ...)
    xy = torch.cat([torch.zeros(B, 1, 2), xy], 1)
    yaw = torch.cat([torch.zeros(B, 1), yaw], 1)
    speed = torch.cat([speed0[:, None], speed], 1)
    t0 = H - 1
    c, s = torch.cos(yaw[:, t0]), torch.sin(yaw[:, t0])
    rot = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)  # (B, 2, 2) world -> local
    local = ((xy - xy[:, t0:t0 + 1])[:, :, None, :] * rot[:, None]).sum(-1)  # (B, H+F, 2)
    rel_yaw = yaw - yaw[:, t0:t0 + 1]
    arr["hist_xy"] = local[:, :H]
    arr["hist_yaw"] = rel_yaw[:, :H]
    arr["hist_speed"] = speed[:, :H]
    arr["hist_mask"] = torch.ones(B, H, dtype=torch.bool)
    arr["hist_actions"] = actions[:, : H - 1]
    arr["size"] = torch.stack([length, torch.full_like(length, 1.8)], -1)
    arr["speed"] = speed[:, t0]
    arr["fut_xy"] = local[:, H:]
    arr["fut_yaw"] = rel_yaw[:, H:]
    arr["fut_actions"] = actions[:, H - 1:]
    arr["fut_mask"] = torch.ones(B, F, dtype=torch.bool)
    n = min(neighbours, cfg.max_neighbours)
    offs = 20.0 * (torch.rand(B, n, 1, 2, generator=g) - 0.5)
    arr["neigh_xy"][:, :n] = arr["hist_xy"][:, None] + offs
    arr["neigh_vel"][:, :n] = torch.randn(B, n, H, 2, generator=g)
    arr["neigh_size"][:, :n] = torch.tensor([4.5, 1.8])
    arr["neigh_mask"][:, :n] = torch.rand(B, n, H, generator=g) > 0.1
    p = min(segments, cfg.max_segments)
    L = cfg.segment_points
    xs = torch.linspace(-5.0, 5.0, L)
    for j in range(p):
        lateral = (j - p / 2) * 3.5
        arr["map_xy"][:, j, :, 0] = xs + (j % 3) * 10.0 - 10.0
        arr["map_xy"][:, j, :, 1] = lateral
    arr["map_type"][:, :p] = torch.randint(0, 7, (B, p), generator=g)
    arr["map_mask"][:, :p] = True
    arr["origin_xy"] = torch.rand(B, 2, generator=g, dtype=torch.float64) * 100
    arr["origin_yaw"] = torch.zeros(B, dtype=torch.float64)
    meta = {"scenario": [f"SYN_{int(m) + 1}" for m in mode], "track_id": [str(i) for i in range(B)]}
    return TrajectoryBatch(**{k: v.contiguous() for k, v in arr.items()}, meta=meta)


def scenario_names(batch: TrajectoryBatch) -> np.ndarray:
    return np.asarray(batch.meta.get("scenario", ["unknown"] * batch.batch_size))
