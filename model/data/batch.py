"""The trajectory sample layout shared by the data pipeline, the models and the service.

One sample is one prediction *target* at its current step t0, in the agent-centric frame of that target:
origin at its position at t0, x axis along its yaw at t0 (paper / reference implementation section 6.6).
Every array below is float32 unless stated; masks are bool (True = present/valid).

Shape glossary: B targets, H history frames (current included, 10 at 10 Hz), F future frames (30),
N neighbours (64), P map segments, L points per segment.

This module is the contract between `model.data` (which fills it), `model.trajectory` (which consumes it) and
`service` (which builds it from a request scene). Change a field only together with all three.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch

# Map segment type ids (index into a one-hot of NUM_MAP_TYPES).
MAP_TYPES: tuple[str, ...] = (
    "solid",  # 0: solid lane marking (line_thin/line_thick without dashed subtype)
    "dashed",  # 1: dashed lane marking
    "virtual",  # 2: virtual boundary (no paint)
    "road_border",  # 3: curbstone, road_border, guard_rail, fence, wall
    "stop_line",  # 4
    "crosswalk",  # 5: pedestrian_marking, zebra_marking
    "other",  # 6: everything else
)
NUM_MAP_TYPES = len(MAP_TYPES)

# Agent type ids.
AGENT_TYPES: tuple[str, ...] = ("car", "truck_bus", "motorcycle", "bicycle", "pedestrian", "unknown")
NUM_AGENT_TYPES = len(AGENT_TYPES)


@dataclass(frozen=True)
class SampleConfig:
    """How a sample is cut from a recording (the paper's setting by default)."""

    history_frames: int = 10  # H, current frame included, at 10 Hz (1 s)
    future_frames: int = 30  # F, at 10 Hz (3 s)
    dt_s: float = 0.1
    max_neighbours: int = 64  # N nearest other agents at t0
    neighbour_radius_m: float = 100.0
    map_radius_m: float = 50.0
    max_segments: int = 128  # P
    segment_points: int = 10  # L points per segment
    segment_length_m: float = 10.0  # polylines are resampled and cut into segments of this length
    stride: int = 1  # frames between consecutive t0 of one track


# name -> (trailing shape as a function of cfg, dtype). Leading dimension B is implicit.
def field_specs(cfg: SampleConfig) -> dict[str, tuple[tuple[int, ...], Any]]:
    """Shapes (without the batch dimension) and numpy dtypes of every array field."""
    H, F, N = cfg.history_frames, cfg.future_frames, cfg.max_neighbours
    P, L = cfg.max_segments, cfg.segment_points
    f32, b = np.float32, np.bool_
    return {
        # target history in its own t0 frame; hist_xy[:, -1] == (0, 0)
        "hist_xy": ((H, 2), f32),  # m
        "hist_yaw": ((H,), f32),  # rad, relative to yaw at t0, wrapped to [-pi, pi)
        "hist_speed": ((H,), f32),  # m/s, >= 0
        "hist_mask": ((H,), b),
        "hist_actions": ((H - 1, 2), f32),  # (acceleration m/s^2, steering rad) between consecutive history frames
        "size": ((2,), f32),  # (length, width) m
        "speed": ((), f32),  # m/s at t0
        "agent_type": ((), np.int64),  # index into AGENT_TYPES
        # neighbours, nearest first, in the target's t0 frame
        "neigh_xy": ((N, H, 2), f32),  # m
        "neigh_yaw": ((N, H), f32),  # rad, relative, wrapped
        "neigh_vel": ((N, H, 2), f32),  # m/s, rotated into the target frame
        "neigh_size": ((N, 2), f32),  # m
        "neigh_type": ((N,), np.int64),
        "neigh_mask": ((N, H), b),  # per frame presence; a padded neighbour is all False
        # map: polylines within map_radius_m cut into segments of L points
        "map_xy": ((P, L, 2), f32),  # m
        "map_type": ((P,), np.int64),  # index into MAP_TYPES
        "map_mask": ((P, L), b),  # per point; a padded segment is all False
        # ground truth (zeros and mask False where unknown, e.g. at serving time)
        "fut_xy": ((F, 2), f32),  # m
        "fut_yaw": ((F,), f32),  # rad, relative
        "fut_actions": ((F, 2), f32),  # (acceleration m/s^2, steering rad), action k moves frame t0+k to t0+k+1
        "fut_mask": ((F,), b),
        # where the frame sits in the world, to map predictions back
        "origin_xy": ((2,), np.float64),  # m, world (map) frame
        "origin_yaw": ((), np.float64),  # rad, world frame
    }


ARRAY_FIELDS: tuple[str, ...] = tuple(field_specs(SampleConfig()).keys())


@dataclass
class TrajectoryBatch:
    """A batch of target samples as torch tensors (see the module docstring for the layout).

    `meta` carries per-sample identifiers (scenario, file, track_id, frame_id) as plain Python lists.
    """

    hist_xy: torch.Tensor
    hist_yaw: torch.Tensor
    hist_speed: torch.Tensor
    hist_mask: torch.Tensor
    hist_actions: torch.Tensor
    size: torch.Tensor
    speed: torch.Tensor
    agent_type: torch.Tensor
    neigh_xy: torch.Tensor
    neigh_yaw: torch.Tensor
    neigh_vel: torch.Tensor
    neigh_size: torch.Tensor
    neigh_type: torch.Tensor
    neigh_mask: torch.Tensor
    map_xy: torch.Tensor
    map_type: torch.Tensor
    map_mask: torch.Tensor
    fut_xy: torch.Tensor
    fut_yaw: torch.Tensor
    fut_actions: torch.Tensor
    fut_mask: torch.Tensor
    origin_xy: torch.Tensor
    origin_yaw: torch.Tensor
    meta: dict[str, list[Any]] = field(default_factory=dict)

    @property
    def batch_size(self) -> int:
        return int(self.hist_xy.shape[0])

    def to(self, device: torch.device | str) -> TrajectoryBatch:
        """Move every tensor to `device` (meta is kept as is)."""
        moved = {f.name: getattr(self, f.name).to(device) for f in fields(self) if f.name != "meta"}
        return TrajectoryBatch(**moved, meta=self.meta)

    def index(self, idx: torch.Tensor | slice | list[int]) -> TrajectoryBatch:
        """Select samples along the batch dimension."""
        sel = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "meta"}
        if isinstance(idx, slice):
            rows = list(range(self.batch_size))[idx]
        else:
            rows = [int(i) for i in (idx.tolist() if isinstance(idx, torch.Tensor) else idx)]
        meta = {k: [v[i] for i in rows] for k, v in self.meta.items()}
        return TrajectoryBatch(**sel, meta=meta)

    @staticmethod
    def from_numpy(arrays: dict[str, np.ndarray], meta: dict[str, list[Any]] | None = None) -> TrajectoryBatch:
        """Build a batch from a dict of stacked numpy arrays (each with a leading B axis)."""
        missing = [name for name in ARRAY_FIELDS if name not in arrays]
        if missing:
            raise KeyError(f"TrajectoryBatch.from_numpy: missing fields {missing}")
        tensors = {name: torch.from_numpy(np.ascontiguousarray(arrays[name])) for name in ARRAY_FIELDS}
        return TrajectoryBatch(**tensors, meta=dict(meta or {}))


_SAME_LAYOUT = ("history_frames", "future_frames", "dt_s", "segment_points", "segment_length_m")
_NEIGH_FIELDS = ("neigh_xy", "neigh_yaw", "neigh_vel", "neigh_size", "neigh_type", "neigh_mask")
_MAP_FIELDS = ("map_xy", "map_type", "map_mask")


def check_restrictable(stored: SampleConfig, wanted: SampleConfig) -> None:
    """Raise ValueError naming the field when samples cut with `stored` cannot be narrowed to `wanted`."""
    for name in _SAME_LAYOUT:
        if getattr(stored, name) != getattr(wanted, name):
            raise ValueError(f"sample config: {name} is {getattr(stored, name)} in the data, "
                             f"{getattr(wanted, name)} in the model; rebuild the cache")
    for name in ("max_neighbours", "neighbour_radius_m", "map_radius_m", "max_segments"):
        if getattr(wanted, name) > getattr(stored, name):
            raise ValueError(f"sample config: the model wants {name}={getattr(wanted, name)}, the data has only "
                             f"{getattr(stored, name)}; rebuild the cache with the larger value")


def restrict_arrays(arrays: dict[str, np.ndarray], stored: SampleConfig, wanted: SampleConfig) -> dict[str, np.ndarray]:
    """Narrow stacked sample arrays cut with `stored` to the neighbours and map segments `wanted` keeps.

    Neighbours are stored nearest first (distance at their last observed frame) and segments nearest first (their
    closest valid point), so the ones within the smaller radii and counts are a prefix: the result equals what the
    sample builder gives with `wanted` directly (up to float32 rounding of distances at the radius).
    The arrays may already be cut to wanted's counts along the neighbour / segment axis.
    """
    check_restrictable(stored, wanted)
    out = dict(arrays)
    N, P = wanted.max_neighbours, wanted.max_segments
    for name in _NEIGH_FIELDS:
        out[name] = np.array(arrays[name][:, :N])
    for name in _MAP_FIELDS:
        out[name] = np.array(arrays[name][:, :P])
    if wanted.neighbour_radius_m < stored.neighbour_radius_m:
        mask = out["neigh_mask"]  # (B, N, H)
        last = mask.shape[-1] - 1 - np.argmax(mask[..., ::-1], axis=-1)  # (B, N) last present frame
        ref = np.take_along_axis(out["neigh_xy"], last[..., None, None], axis=2)[:, :, 0]  # (B, N, 2)
        far = (np.linalg.norm(ref, axis=-1) > wanted.neighbour_radius_m) | ~mask.any(-1)  # (B, N)
        _clear(out, _NEIGH_FIELDS, far)
    if wanted.map_radius_m < stored.map_radius_m:
        dist = np.where(out["map_mask"], np.linalg.norm(out["map_xy"], axis=-1), np.inf).min(-1)  # (B, P)
        _clear(out, _MAP_FIELDS, dist > wanted.map_radius_m)
    return out


def _clear(arrays: dict[str, np.ndarray], names: tuple[str, ...], drop: np.ndarray) -> None:
    """Zero the entries `drop` (B, K) of every field in `names` (masks False): padding, as the builder leaves it."""
    for name in names:
        arrays[name][drop] = 0


def empty_arrays(cfg: SampleConfig, batch: int) -> dict[str, np.ndarray]:
    """Zero-filled arrays (masks False) for `batch` samples, ready to be filled in place."""
    return {name: np.zeros((batch, *shape), dtype=dtype) for name, (shape, dtype) in field_specs(cfg).items()}


def collate(samples: list[dict[str, np.ndarray]], meta: dict[str, list[Any]] | None = None) -> TrajectoryBatch:
    """Stack single-sample dicts (no leading axis) into a TrajectoryBatch."""
    stacked = {name: np.stack([s[name] for s in samples]) for name in ARRAY_FIELDS}
    return TrajectoryBatch.from_numpy(stacked, meta)
