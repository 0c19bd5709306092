"""Trajectory requests and responses: proto <-> domain, with every validation that names the offending field.

Bad input raises InvalidRequest("scene.agents[2].x_m", ...). The response modes are written by service.convert.wire.
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Iterable

import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb

from model.trajectory.serving import (
    AGENT_TYPE_INDEX,
    MAP_TYPES,
    VEHICLE_TYPES,
    AgentHistory,
    MapPolylines,
    SampleConfig,
)
from service.convert.messages import model_to_proto, timing_to_proto
from service.convert.wire import modes_wire
from service.errors import InvalidRequest
from service.requests import AgentFuture, Header, TrajectoryRequest, TrajectoryResponse
from service.settings import Settings

GRID_TOLERANCE = 0.25  # a state's t_s may be off the model's time grid by this fraction of dt_s
# planners that send the same inline map every cycle: validated and segment-indexed once (LRU by content)
INLINE_MAP_CACHE = 32
_INLINE_MAPS: OrderedDict[tuple, MapPolylines] = OrderedDict()
# physical ranges (beyond them a number is a unit or encoding error, and would overflow the features)
RANGES = {"t_s": 1e4, "x_m": 1e7, "y_m": 1e7, "heading_rad": 1e3, "speed_mps": 150.0, "length_m": 50.0,
          "width_m": 50.0}


def _finite(value: float, field: str) -> float:
    if not math.isfinite(value):
        raise InvalidRequest(field, f"must be a finite number, got {value}")
    bound = RANGES.get(field.rsplit(".", 1)[-1])
    if bound is not None and abs(value) > bound:
        raise InvalidRequest(field, f"{value} is outside [-{bound:g}, {bound:g}]")
    return value


STATE_FIELDS = ("t_s", "x_m", "y_m", "heading_rad", "speed_mps")
_STATE_BOUNDS = np.array([RANGES[f] for f in STATE_FIELDS])


def _state_values(states, where: str) -> np.ndarray:
    """(S, 5) float64 of (t_s, x_m, y_m, heading_rad, speed_mps), checked finite and in range at once."""
    vals = np.array([(s.t_s, s.x_m, s.y_m, s.heading_rad, s.speed_mps) for s in states], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(vals) | (np.abs(vals) > _STATE_BOUNDS)
    if bad.any():
        j, c = (int(x) for x in np.argwhere(bad)[0])
        _finite(float(vals[j, c]), f"{where}[{j}].{STATE_FIELDS[c]}")  # raises, naming the field
    return vals


def _grid_index(t_s: float, dt_s: float, field: str) -> int:
    """Steps from the grid origin for a time stamp that must lie on the dt grid."""
    k = round(t_s / dt_s)
    if abs(t_s - k * dt_s) > GRID_TOLERANCE * dt_s:
        raise InvalidRequest(field, f"{t_s} s is not on the model's {dt_s} s time grid")
    return int(k)


def _agent_from_proto(agent: pb.Agent, where: str, cfg: SampleConfig, limits: Settings) -> AgentHistory:
    H = cfg.history_frames
    if not agent.agent_id:
        raise InvalidRequest(f"{where}.agent_id", "missing")
    if agent.agent_type not in AGENT_TYPE_INDEX:
        raise InvalidRequest(f"{where}.agent_type", f"unknown type {agent.agent_type!r}; one of "
                                                    f"{sorted(AGENT_TYPE_INDEX)}")
    for name in ("length_m", "width_m"):
        value = _finite(getattr(agent, name), f"{where}.{name}")
        if value <= 0:
            raise InvalidRequest(f"{where}.{name}", f"must be > 0, got {value}")
    if not agent.states:
        raise InvalidRequest(f"{where}.states", "no states")
    if len(agent.states) > limits.max_states_per_agent:
        raise InvalidRequest(f"{where}.states", f"{len(agent.states)} states exceed the limit "
                                                f"{limits.max_states_per_agent}")
    vals = _state_values(agent.states, f"{where}.states")  # (S, 5)
    dt = cfg.dt_s
    k = np.rint(vals[:, 0] / dt)  # grid steps from now, <= 0 for history
    off_grid = np.abs(vals[:, 0] - k * dt) > GRID_TOLERANCE * dt
    if off_grid.any():
        j = int(np.flatnonzero(off_grid)[0])
        raise InvalidRequest(f"{where}.states[{j}].t_s", f"{vals[j, 0]} s is not on the model's {dt} s time grid")
    if (k > 0).any():
        j = int(np.flatnonzero(k > 0)[0])
        raise InvalidRequest(f"{where}.states[{j}].t_s",
                             f"{vals[j, 0]} s lies in the future; history states have t_s <= 0")
    slot = (H - 1 + k).astype(np.int64)
    keep = np.flatnonzero(slot >= 0)  # older states than the model's history window are not needed
    seen: dict[int, int] = {}
    for j in keep.tolist():
        if slot[j] in seen:
            raise InvalidRequest(f"{where}.states[{j}].t_s",
                                 f"two states of agent {agent.agent_id!r} at t_s = {vals[j, 0]} s")
        seen[slot[j]] = j
    xy, yaw, vel = np.zeros((H, 2)), np.zeros(H), np.zeros((H, 2))
    mask = np.zeros(H, bool)
    s, v = slot[keep], vals[keep]
    xy[s], yaw[s], mask[s] = v[:, 1:3], v[:, 3], True
    vel[s] = v[:, 4:5] * np.stack([np.cos(v[:, 3]), np.sin(v[:, 3])], axis=-1)
    return AgentHistory(agent.agent_id, agent.agent_type, xy, yaw, vel, mask, agent.length_m, agent.width_m)


def _map_from_proto(ctx: pb.MapContext, maps: dict[str, MapPolylines], limits: Settings) -> MapPolylines | None:
    source = ctx.WhichOneof("source")
    if source is None:
        return None
    if source == "map_id":
        if ctx.map_id not in maps:
            raise InvalidRequest("scene.map.map_id", f"unknown map {ctx.map_id!r}; loaded: {sorted(maps)}")
        return maps[ctx.map_id]
    key = (hashlib.blake2b(ctx.inline_map.SerializeToString(deterministic=True), digest_size=16).digest(),
           limits.max_polylines, limits.max_points_per_polyline)
    cached = _INLINE_MAPS.get(key)
    if cached is not None:
        _INLINE_MAPS.move_to_end(key)
        return cached
    polylines = _inline_map(ctx.inline_map, limits)
    _INLINE_MAPS[key] = polylines
    if len(_INLINE_MAPS) > INLINE_MAP_CACHE:
        _INLINE_MAPS.popitem(last=False)
    return polylines


def _inline_map(inline: pb.InlineMap, limits: Settings) -> MapPolylines:
    lines = inline.polylines
    if len(lines) > limits.max_polylines:
        raise InvalidRequest("scene.map.inline_map.polylines", f"{len(lines)} polylines exceed the limit "
                                                               f"{limits.max_polylines}")
    polylines, types = [], []
    for i, line in enumerate(lines):
        where = f"scene.map.inline_map.polylines[{i}]"
        if line.type not in MAP_TYPES:
            raise InvalidRequest(f"{where}.type", f"unknown type {line.type!r}; one of {list(MAP_TYPES)}")
        if not 2 <= len(line.points) <= limits.max_points_per_polyline:
            raise InvalidRequest(f"{where}.points", f"{len(line.points)} points; need 2 to "
                                                    f"{limits.max_points_per_polyline}")
        pts = np.array([(p.x_m, p.y_m) for p in line.points], dtype=np.float64)
        ok = np.isfinite(pts).all(axis=1) & (np.abs(pts) <= RANGES["x_m"]).all(axis=1)
        if not ok.all():
            bad = int(np.flatnonzero(~ok)[0])
            raise InvalidRequest(f"{where}.points[{bad}]", f"must be finite numbers within +-{RANGES['x_m']:g} m")
        polylines.append(pts)
        types.append(MAP_TYPES.index(line.type))
    return MapPolylines(polylines, types)


def _valid_agents_at_once(agents, cfg: SampleConfig, limits: Settings) -> list[AgentHistory] | None:
    """The histories of a scene in one vectorised pass, or None when anything is invalid.

    Same values as `_agent_from_proto` agent by agent (bit for bit); on None the caller runs that per-agent path,
    which raises the error naming the first offending field.
    """
    H, dt = cfg.history_frames, cfg.dt_s
    counts, ids = [], set()
    for agent in agents:
        n = len(agent.states)
        if (not agent.agent_id or agent.agent_id in ids or agent.agent_type not in AGENT_TYPE_INDEX
                or not 0 < n <= limits.max_states_per_agent or not 0 < agent.length_m <= RANGES["length_m"]
                or not 0 < agent.width_m <= RANGES["width_m"]):  # the comparisons are False for NaN
            return None
        ids.add(agent.agent_id)
        counts.append(n)
    vals = np.array([(s.t_s, s.x_m, s.y_m, s.heading_rad, s.speed_mps) for a in agents for s in a.states],
                    dtype=np.float64)  # (S, 5) over all agents
    with np.errstate(invalid="ignore"):
        if (~np.isfinite(vals) | (np.abs(vals) > _STATE_BOUNDS)).any():
            return None
    k = np.rint(vals[:, 0] / dt)  # grid steps from now
    if (np.abs(vals[:, 0] - k * dt) > GRID_TOLERANCE * dt).any() or (k > 0).any():
        return None
    slot = (H - 1 + k).astype(np.int64)
    keep = slot >= 0  # older states than the history window are not needed
    flat = np.repeat(np.arange(len(agents)), counts)[keep] * H + slot[keep]  # (agent, frame) -> row
    if len(np.unique(flat)) != len(flat):  # two states of one agent on one frame
        return None
    A, v = len(agents), vals[keep]
    xy, yaw, vel, mask = np.zeros((A * H, 2)), np.zeros(A * H), np.zeros((A * H, 2)), np.zeros(A * H, bool)
    xy[flat], yaw[flat], mask[flat] = v[:, 1:3], v[:, 3], True
    vel[flat] = v[:, 4:5] * np.stack([np.cos(v[:, 3]), np.sin(v[:, 3])], axis=-1)
    xy, yaw, vel, mask = xy.reshape(A, H, 2), yaw.reshape(A, H), vel.reshape(A, H, 2), mask.reshape(A, H)
    return [AgentHistory(a.agent_id, a.agent_type, xy[i], yaw[i], vel[i], mask[i], a.length_m, a.width_m)
            for i, a in enumerate(agents)]


def _scene_agents(scene: pb.Scene, cfg: SampleConfig, limits: Settings) -> list[AgentHistory]:
    if not scene.agents:
        raise InvalidRequest("scene.agents", "no agents")
    if len(scene.agents) > limits.max_agents:
        raise InvalidRequest("scene.agents", f"{len(scene.agents)} agents exceed the limit {limits.max_agents}")
    fast = _valid_agents_at_once(scene.agents, cfg, limits)
    if fast is not None:
        return fast
    agents, seen = [], set()  # something is wrong: agent by agent, to name the first bad field
    for i, agent in enumerate(scene.agents):
        history = _agent_from_proto(agent, f"scene.agents[{i}]", cfg, limits)
        if history.track_id in seen:
            raise InvalidRequest(f"scene.agents[{i}].agent_id", f"duplicate id {history.track_id!r}")
        seen.add(history.track_id)
        agents.append(history)
    return agents


def _targets(scene: pb.Scene, agents: list[AgentHistory], limits: Settings, default: Iterable[str]) -> list[str]:
    by_id = {a.track_id: a for a in agents}
    targets = list(scene.target_ids) or list(default)
    if not targets:
        raise InvalidRequest("scene.target_ids", "empty, and no vehicle is observed at t_s = 0 to predict")
    if len(targets) > limits.max_targets:
        raise InvalidRequest("scene.target_ids", f"{len(targets)} targets exceed the limit {limits.max_targets}")
    if len(set(targets)) != len(targets):
        raise InvalidRequest("scene.target_ids", "duplicate target ids")
    for i, t in enumerate(targets):
        if t not in by_id:
            raise InvalidRequest(f"scene.target_ids[{i}]", f"{t!r} is not among the agents")
        if not by_id[t].mask[-1]:
            raise InvalidRequest(f"scene.target_ids[{i}]", f"{t!r} has no state at t_s = 0")
    return targets


def _header(h: pb.Header) -> Header:
    return Header(int(h.stamp_ns), h.frame_id, int(h.seq))


def trajectory_request_from_proto(request: pb.PredictTrajectoriesRequest, cfg: SampleConfig,
                                  maps: dict[str, MapPolylines], limits: Settings) -> TrajectoryRequest:
    """Validate a Predict request (see the proto) and build the domain request."""
    if not request.HasField("scene"):
        raise InvalidRequest("scene", "missing")
    scene = request.scene
    agents = _scene_agents(scene, cfg, limits)
    vehicles = [a.track_id for a in agents if a.agent_type in VEHICLE_TYPES and a.mask[-1]][: limits.max_targets]
    targets = _targets(scene, agents, limits, vehicles)
    return TrajectoryRequest(_header(scene.header), scene.scene_id, agents, targets,
                             _map_from_proto(scene.map, maps, limits))


def _future_from_proto(future: pb.AgentFuture, where: str, cfg: SampleConfig) -> AgentFuture:
    F = cfg.future_frames
    xy, yaw, mask = np.zeros((F, 2)), np.zeros(F), np.zeros(F, bool)
    for j, st in enumerate(future.states):
        sw = f"{where}.states[{j}]"
        for name in ("t_s", "x_m", "y_m", "heading_rad", "speed_mps"):
            _finite(getattr(st, name), f"{sw}.{name}")
        k = _grid_index(st.t_s, cfg.dt_s, f"{sw}.t_s")
        if not 1 <= k <= F:
            raise InvalidRequest(f"{sw}.t_s", f"{st.t_s} s is outside the model's future (dt_s to {F * cfg.dt_s} s)")
        if mask[k - 1]:
            raise InvalidRequest(f"{sw}.t_s", f"two future states at t_s = {st.t_s} s")
        xy[k - 1], yaw[k - 1], mask[k - 1] = (st.x_m, st.y_m), st.heading_rad, True
    if not mask.any():
        raise InvalidRequest(f"{where}.states", "no future states")
    return AgentFuture(xy, yaw, mask)


def reconstruct_request_from_proto(request: pb.ReconstructTrajectoriesRequest, cfg: SampleConfig,
                                   maps: dict[str, MapPolylines], limits: Settings) -> TrajectoryRequest:
    """Validate a Reconstruct request: a scene plus one ground-truth future per target."""
    if not request.HasField("scene"):
        raise InvalidRequest("scene", "missing")
    scene = request.scene
    if not request.futures:
        raise InvalidRequest("futures", "Reconstruct needs the ground-truth future of every target")
    agents = _scene_agents(scene, cfg, limits)
    futures: dict[str, AgentFuture] = {}
    for i, fut in enumerate(request.futures):
        if fut.agent_id in futures:
            raise InvalidRequest(f"futures[{i}].agent_id", f"duplicate future for {fut.agent_id!r}")
        futures[fut.agent_id] = _future_from_proto(fut, f"futures[{i}]", cfg)
    targets = _targets(scene, agents, limits, list(futures))
    for t in targets:
        if t not in futures:
            raise InvalidRequest("futures", f"no future for target {t!r}")
    extra = [a for a in futures if a not in targets]
    if extra:
        raise InvalidRequest("futures", f"future for {extra[0]!r}, which is not a target")
    return TrajectoryRequest(_header(scene.header), scene.scene_id, agents, targets,
                             _map_from_proto(scene.map, maps, limits), futures)


def _header_to_proto(h: Header) -> pb.Header:
    return pb.Header(stamp_ns=h.stamp_ns, frame_id=h.frame_id, seq=h.seq)


def trajectory_response_to_proto(resp: TrajectoryResponse) -> pb.PredictTrajectoriesResponse:
    out = pb.PredictTrajectoriesResponse(
        header=_header_to_proto(resp.header), scene_id=resp.scene_id, method=resp.method,
        model=model_to_proto(resp.model), timing=timing_to_proto(resp.timing), time_step_s=resp.dt_s,
    )
    for a in resp.agents:
        out.agents.add(agent_id=a.agent_id).MergeFromString(modes_wire(a, resp.dt_s))
    return out


def _metrics_to_proto(m: dict[str, float]) -> pb.ReconstructionMetrics:
    return pb.ReconstructionMetrics(min_ade_m=m["min_ade_m"], min_fde_m=m["min_fde_m"], nll=m["nll"])


def reconstruct_response_to_proto(resp: TrajectoryResponse) -> pb.ReconstructTrajectoriesResponse:
    out = pb.ReconstructTrajectoriesResponse(
        header=_header_to_proto(resp.header), scene_id=resp.scene_id,
        mean_metrics=_metrics_to_proto(resp.mean_metrics or {}), method=resp.method,
        model=model_to_proto(resp.model), timing=timing_to_proto(resp.timing),
    )
    for a in resp.agents:
        out.agents.add(agent_id=a.agent_id, metrics=_metrics_to_proto(a.metrics or {})).MergeFromString(
            modes_wire(a, resp.dt_s))
    return out
