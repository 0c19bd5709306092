"""A scene at one instant (agent histories + map) and the one function that turns it into model samples.

`build_samples` is used by the service (a request scene) and by the cache builder (then `features.future_features`
adds the ground truth), so serving and training see identical features. Layout: `model.data.batch.field_specs`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.data.batch import SampleConfig, empty_arrays
from model.data.features import (
    AGENT_TYPE_INDEX,
    history_actions,
    rotate,
    rotation,
    to_agent_frame,
    wrap_angle,
)
from model.data.segments import SegmentIndex


@dataclass
class AgentHistory:
    """One agent's last H frames (last row = t0), world frame."""

    track_id: str
    agent_type: str  # INTERACTION names: car, truck, bus, motorcycle, bicycle, pedestrian/bicycle, pedestrian
    xy_m: np.ndarray  # (H, 2) world m
    yaw_rad: np.ndarray  # (H,) world rad
    vel_mps: np.ndarray  # (H, 2) world m/s
    mask: np.ndarray  # (H,) bool, True where the frame is observed
    length_m: float
    width_m: float


@dataclass
class MapPolylines:
    """World-frame map polylines with MAP_TYPES ids; `.index(...)` cuts and indexes them once (cached)."""

    polylines: list[np.ndarray]  # each (n, 2) m
    types: list[int]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def index(self, segment_length_m: float, segment_points: int) -> SegmentIndex:
        key = (float(segment_length_m), int(segment_points))
        if key not in self._cache:
            if len(self.polylines) != len(self.types):
                raise ValueError(f"MapPolylines: {len(self.polylines)} polylines but {len(self.types)} types")
            self._cache[key] = SegmentIndex.build(self.polylines, self.types, *key)
        return self._cache[key]


def _stack_agents(agents: list[AgentHistory], H: int) -> dict[str, np.ndarray]:
    """Validate and stack the agents into (A, ...) arrays; raise ValueError naming the agent and field.

    Valid scenes (the serving hot path) are stacked and checked in one vectorised pass; when that finds anything
    wrong, `_stack_agents_one_by_one` runs to name the first offending agent and field.
    """
    A = len(agents)
    if A == 0:
        return _stack_agents_one_by_one(agents, H)
    try:
        mask = np.array([np.asarray(ag.mask, dtype=bool) for ag in agents])  # (A, H)
        xy = np.array([np.asarray(ag.xy_m, dtype=np.float64) for ag in agents])  # (A, H, 2)
        yaw = np.array([np.asarray(ag.yaw_rad, dtype=np.float64) for ag in agents])  # (A, H)
        vel = np.array([np.asarray(ag.vel_mps, dtype=np.float64) for ag in agents])  # (A, H, 2)
        size = np.array([(ag.length_m, ag.width_m) for ag in agents], dtype=np.float64)  # (A, 2)
    except (ValueError, TypeError):  # ragged shapes or non-numbers
        return _stack_agents_one_by_one(agents, H)
    if (mask.shape, xy.shape, yaw.shape, vel.shape) != ((A, H), (A, H, 2), (A, H), (A, H, 2)):
        return _stack_agents_one_by_one(agents, H)
    typ = [AGENT_TYPE_INDEX.get(ag.agent_type, -1) for ag in agents]
    ok = (min(typ) >= 0 and np.isfinite(size).all() and (size > 0).all() and np.isfinite(xy[mask]).all()
          and np.isfinite(yaw[mask]).all() and np.isfinite(vel[mask]).all())
    if not ok:
        return _stack_agents_one_by_one(agents, H)
    xy[~mask], yaw[~mask], vel[~mask] = 0.0, 0.0, 0.0
    return {"xy": xy, "yaw": yaw, "vel": vel, "mask": mask, "size": size, "type": np.asarray(typ, dtype=np.int64)}


def _stack_agents_one_by_one(agents: list[AgentHistory], H: int) -> dict[str, np.ndarray]:
    """`_stack_agents` agent by agent: raises on the first bad agent and field (same arrays when all are valid)."""
    A = len(agents)
    xy, yaw, vel = np.zeros((A, H, 2)), np.zeros((A, H)), np.zeros((A, H, 2))
    mask, size, typ = np.zeros((A, H), bool), np.zeros((A, 2)), np.zeros(A, np.int64)
    for i, ag in enumerate(agents):
        for name, arr, shape in (("xy_m", ag.xy_m, (H, 2)), ("yaw_rad", ag.yaw_rad, (H,)),
                                 ("vel_mps", ag.vel_mps, (H, 2)), ("mask", ag.mask, (H,))):
            if np.shape(arr) != shape:
                raise ValueError(f"agent {ag.track_id!r}: {name} has shape {np.shape(arr)}, expected {shape}")
        m = np.asarray(ag.mask, dtype=bool)
        for name, arr in (("xy_m", ag.xy_m), ("yaw_rad", ag.yaw_rad), ("vel_mps", ag.vel_mps)):
            a = np.asarray(arr, dtype=np.float64)
            if not np.isfinite(a[m]).all():
                raise ValueError(f"agent {ag.track_id!r}: {name} has NaN or infinite values in observed frames")
        if ag.agent_type not in AGENT_TYPE_INDEX:
            raise ValueError(f"agent {ag.track_id!r}: unknown agent_type {ag.agent_type!r}")
        if not (np.isfinite(ag.length_m) and np.isfinite(ag.width_m) and ag.length_m > 0 and ag.width_m > 0):
            raise ValueError(f"agent {ag.track_id!r}: length_m/width_m must be finite and > 0")
        xy[i], yaw[i], vel[i], mask[i] = ag.xy_m, ag.yaw_rad, ag.vel_mps, m
        size[i], typ[i] = (ag.length_m, ag.width_m), AGENT_TYPE_INDEX[ag.agent_type]
    xy[~mask], yaw[~mask], vel[~mask] = 0.0, 0.0, 0.0
    return {"xy": xy, "yaw": yaw, "vel": vel, "mask": mask, "size": size, "type": typ}


def _last_valid(mask: np.ndarray) -> np.ndarray:
    """(A, H) -> (A,) index of the last observed frame (0 when none)."""
    H = mask.shape[1]
    return H - 1 - np.argmax(mask[:, ::-1], axis=1)


def build_samples(agents: list[AgentHistory], target_ids: list[str], map_polylines: MapPolylines | None,
                  cfg: SampleConfig) -> dict[str, np.ndarray]:
    """Samples for `target_ids` (each must be observed at t0), arrays per `batch.field_specs` with leading B.

    fut_* are zero and fut_mask False; raises ValueError naming the agent or field on bad input.
    """
    H = cfg.history_frames
    ids = [a.track_id for a in agents]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ValueError(f"duplicate agent track_id {dup!r}")
    pos = {tid: i for i, tid in enumerate(ids)}
    unknown = [t for t in target_ids if t not in pos]
    if unknown:
        raise ValueError(f"target {unknown[0]!r} is not among the agents")
    st = _stack_agents(agents, H)
    tgt = np.asarray([pos[t] for t in target_ids], dtype=np.int64)  # (B,)
    B = len(tgt)
    out = empty_arrays(cfg, B)
    if B == 0:
        return out
    absent = [target_ids[b] for b in range(B) if not st["mask"][tgt[b], -1]]
    if absent:
        raise ValueError(f"target {absent[0]!r} is not observed at t0 (mask[-1] is False)")

    origin, yaw0 = st["xy"][tgt, -1], st["yaw"][tgt, -1]  # (B, 2), (B,)
    rot = rotation(yaw0)  # (B, 2, 2)
    hm = st["mask"][tgt]  # (B, H)
    hist_xy = np.where(hm[..., None], to_agent_frame(st["xy"][tgt], origin, rot), 0.0)
    hist_yaw = np.where(hm, wrap_angle(st["yaw"][tgt] - yaw0[:, None]), 0.0)
    hist_speed = np.where(hm, np.linalg.norm(st["vel"][tgt], axis=-1), 0.0)
    length = st["size"][tgt, 0]
    out["hist_xy"][:] = hist_xy
    out["hist_yaw"][:] = hist_yaw
    out["hist_speed"][:] = hist_speed
    out["hist_mask"][:] = hm
    out["hist_actions"][:] = history_actions(hist_xy, hist_yaw, hist_speed, hm, length, cfg.dt_s)
    out["size"][:] = st["size"][tgt]
    out["speed"][:] = hist_speed[:, -1]
    out["agent_type"][:] = st["type"][tgt]
    out["origin_xy"][:] = origin
    out["origin_yaw"][:] = yaw0

    _fill_neighbours(out, st, tgt, origin, yaw0, rot, cfg)
    if map_polylines is not None:
        _fill_map(out, map_polylines, origin, rot, cfg)
    return out


def _fill_neighbours(out, st, tgt, origin, yaw0, rot, cfg: SampleConfig) -> None:
    """Nearest `max_neighbours` other agents (by distance at their last observed frame) within the radius."""
    A, N = len(st["type"]), cfg.max_neighbours
    if A <= 1 or N == 0:
        return
    ref = st["xy"][np.arange(A), _last_valid(st["mask"])]  # (A, 2)
    dist = np.linalg.norm(ref[None] - origin[:, None], axis=-1)  # (B, A)
    present = st["mask"].any(axis=1)
    dist = np.where(present[None] & (dist <= cfg.neighbour_radius_m), dist, np.inf)
    dist[np.arange(len(tgt)), tgt] = np.inf
    k = min(N, A)
    order = np.argsort(dist, axis=1, kind="stable")[:, :k]  # (B, k)
    valid = np.take_along_axis(dist, order, axis=1) < np.inf  # (B, k)
    m = st["mask"][order] & valid[..., None]  # (B, k, H)
    out["neigh_xy"][:, :k] = np.where(m[..., None], to_agent_frame(st["xy"][order], origin, rot), 0.0)
    out["neigh_yaw"][:, :k] = np.where(m, wrap_angle(st["yaw"][order] - yaw0[:, None, None]), 0.0)
    out["neigh_vel"][:, :k] = np.where(m[..., None], rotate(st["vel"][order], rot), 0.0)
    out["neigh_size"][:, :k] = np.where(valid[..., None], st["size"][order], 0.0)
    out["neigh_type"][:, :k] = np.where(valid, st["type"][order], 0)
    out["neigh_mask"][:, :k] = m


def _fill_map(out, map_polylines: MapPolylines, origin, rot, cfg: SampleConfig) -> None:
    """Segments with a point within map_radius_m of the target, nearest first, in the agent frame."""
    index = map_polylines.index(cfg.segment_length_m, cfg.segment_points)
    for b, seg in enumerate(index.query(origin, cfg.map_radius_m, cfg.max_segments)):
        n = len(seg)
        if n == 0:
            continue
        xy = to_agent_frame(index.xy[seg][None], origin[b : b + 1], rot[b : b + 1])[0]  # (n, L, 2)
        m = index.mask[seg]
        out["map_xy"][b, :n] = np.where(m[..., None], xy, 0.0)
        out["map_type"][b, :n] = index.types[seg]
        out["map_mask"][b, :n] = m
