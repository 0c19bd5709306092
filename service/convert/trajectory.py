"""Wire conversion: proto <-> domain requests/responses, with every validation that names the offending field.

The REST adapter parses JSON into the same proto messages (google.protobuf.json_format) and then uses these
functions, so both transports validate identically. Bad input raises InvalidRequest("scene.agents[2].x_m", ...).
"""

from __future__ import annotations

import hashlib
import io
import math
from collections import OrderedDict
from collections.abc import Iterable

import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb
from google.protobuf import json_format
from google.protobuf.message import Message
from PIL import Image

from model.trajectory.serving import (
    AGENT_TYPE_INDEX,
    MAP_TYPES,
    VEHICLE_TYPES,
    AgentHistory,
    MapPolylines,
    SampleConfig,
)
from service.errors import InvalidRequest
from service.requests import (
    AgentFuture,
    Header,
    ImageReconstructRequest,
    ImageResponse,
    ImageSampleRequest,
    TrajectoryRequest,
    TrajectoryResponse,
)
from service.settings import Settings

GRID_TOLERANCE = 0.25  # a state's t_s may be off the model's time grid by this fraction of dt_s
IMAGE_SIZE = 64
MAX_IMAGE_SIDE = 4096  # pixels; larger images are refused before decoding the pixels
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


# ---------------------------------------------------------------- scenes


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


# Response modes are written straight in the protobuf wire format by numpy (one structured array per agent)
# instead of as M x T TrajectoryPoint objects: building ~200 point messages in Python was the largest per-target
# cost of the response and competed with the compute thread for the GIL. The layout below is checked against the
# descriptors at import, so a proto change that breaks it fails loudly rather than writing wrong bytes.
POINT_FIELDS = ("t_s", "x_m", "y_m", "heading_rad", "cov_xx_m2", "cov_xy_m2", "cov_yy_m2")
_WIRE_FIXED64, _WIRE_LEN = 1, 2
_POINT_BYTES = len(POINT_FIELDS) * 9  # per field: 1 key byte + 8 bytes little-endian double
# one repeated `points` element of a Mode: key, length, then the fields
_POINT_DTYPE = np.dtype([("key", "u1"), ("len", "u1")]
                        + [(n, t) for f in POINT_FIELDS for n, t in ((f"k_{f}", "u1"), (f, "<f8"))])


def _check_wire_layout() -> None:
    point = pb.TrajectoryPoint.DESCRIPTOR
    for number, name in enumerate(POINT_FIELDS, start=1):
        fd = point.fields_by_name[name]
        if fd.number != number or fd.type != fd.TYPE_DOUBLE:
            raise RuntimeError(f"TrajectoryPoint.{name} is not double field {number}; update service/convert.py")
    prob, points = pb.Mode.DESCRIPTOR.fields_by_name["probability"], pb.Mode.DESCRIPTOR.fields_by_name["points"]
    if (prob.number, prob.type, points.number) != (1, prob.TYPE_DOUBLE, 2):
        raise RuntimeError("Mode is not (double probability = 1, repeated points = 2); update service/convert.py")
    for msg in (pb.AgentPrediction, pb.AgentReconstruction):
        if msg.DESCRIPTOR.fields_by_name["modes"].number != 2:
            raise RuntimeError(f"{msg.DESCRIPTOR.name}.modes is not field 2; update service/convert.py")
    if _POINT_BYTES >= 128 or _POINT_DTYPE.itemsize != _POINT_BYTES + 2:
        raise RuntimeError("TrajectoryPoint no longer fits a one-byte length")


_check_wire_layout()


def _key(number: int, wire_type: int) -> int:
    return (number << 3) | wire_type


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | 0x80 if n else byte)
        if not n:
            return bytes(out)


def _modes_wire(agent, dt_s: float) -> bytes:
    """The `repeated Mode modes = 2` field of an AgentPrediction/AgentReconstruction, as wire bytes.

    Parsing these bytes gives exactly the message that pb.Mode(probability=..., points=[pb.TrajectoryPoint(...)])
    builds (tests/unit/service/test_convert.py checks equality against that construction).
    """
    M, T = agent.xy_m.shape[:2]
    pts = np.empty((M, T), _POINT_DTYPE)
    pts["key"], pts["len"] = _key(2, _WIRE_LEN), _POINT_BYTES
    for number, name in enumerate(POINT_FIELDS, start=1):
        pts[f"k_{name}"] = _key(number, _WIRE_FIXED64)
    pts["t_s"] = (np.arange(T) + 1) * dt_s  # (T,) broadcast over modes
    pts["x_m"], pts["y_m"] = agent.xy_m[..., 0], agent.xy_m[..., 1]
    pts["heading_rad"] = agent.yaw_rad
    pts["cov_xx_m2"], pts["cov_xy_m2"], pts["cov_yy_m2"] = (agent.cov_m2[..., 0, 0], agent.cov_m2[..., 0, 1],
                                                            agent.cov_m2[..., 1, 1])
    prob = np.asarray(agent.prob, "<f8")
    mode_len = 9 + T * _POINT_DTYPE.itemsize
    head = bytes([_key(2, _WIRE_LEN)]) + _varint(mode_len) + bytes([_key(1, _WIRE_FIXED64)])
    parts = []
    for m in range(M):
        parts += [head, prob[m].tobytes(), pts[m].tobytes()]
    return b"".join(parts)


def _model_to_proto(model: dict[str, str]) -> pb.ModelVersion:
    return pb.ModelVersion(**{k: model.get(k, "") for k in ("name", "version", "bundle_hash", "variant")})


def _timing_to_proto(t) -> pb.ServerTiming:
    return pb.ServerTiming(queue_us=t.queue_us, compute_us=t.compute_us, total_us=t.total_us,
                           batch_size=t.batch_size, bucket=t.bucket)


def trajectory_response_to_proto(resp: TrajectoryResponse) -> pb.PredictTrajectoriesResponse:
    out = pb.PredictTrajectoriesResponse(
        header=_header_to_proto(resp.header), scene_id=resp.scene_id, method=resp.method,
        model=_model_to_proto(resp.model), timing=_timing_to_proto(resp.timing), time_step_s=resp.dt_s,
    )
    for a in resp.agents:
        out.agents.add(agent_id=a.agent_id).MergeFromString(_modes_wire(a, resp.dt_s))
    return out


def _metrics_to_proto(m: dict[str, float]) -> pb.ReconstructionMetrics:
    return pb.ReconstructionMetrics(min_ade_m=m["min_ade_m"], min_fde_m=m["min_fde_m"], nll=m["nll"])


def reconstruct_response_to_proto(resp: TrajectoryResponse) -> pb.ReconstructTrajectoriesResponse:
    out = pb.ReconstructTrajectoriesResponse(
        header=_header_to_proto(resp.header), scene_id=resp.scene_id,
        mean_metrics=_metrics_to_proto(resp.mean_metrics or {}), method=resp.method,
        model=_model_to_proto(resp.model), timing=_timing_to_proto(resp.timing),
    )
    for a in resp.agents:
        out.agents.add(agent_id=a.agent_id, metrics=_metrics_to_proto(a.metrics or {})).MergeFromString(
            _modes_wire(a, resp.dt_s))
    return out


def model_info_to_proto(info: dict) -> pb.ModelInfo:
    msg = pb.ModelInfo(
        domain=info["domain"], loaded=info["loaded"], model=_model_to_proto(info["model"]), device=info["device"],
        latent_method=info.get("latent_method", ""), inference=info.get("inference", ""),
        num_modes=info.get("num_modes", 0), history_frames=info.get("history_frames", 0),
        future_frames=info.get("future_frames", 0), dt_s=info.get("dt_s", 0.0),
        map_ids=info.get("map_ids", []), agent_types=info.get("agent_types", []), map_types=info.get("map_types", []),
        attribute_names=info.get("attribute_names", []), image_methods=info.get("image_methods", []),
        limits=pb.InputLimits(**info["limits"]), buckets=info.get("buckets", []),
        max_batch_size=info.get("max_batch_size", 0), determinism=info.get("determinism", ""),
    )
    msg.versions.update(info.get("versions", {}))
    return msg


# ---------------------------------------------------------------- images


def _flags(msg: Message, names_field: str, flags_field: str, attribute_names: list[str], oneof: str) -> np.ndarray:
    which = msg.WhichOneof(oneof)
    if which is None:
        raise InvalidRequest(oneof, f"set either {names_field} or {flags_field}")
    out = np.zeros(len(attribute_names), np.float32)
    if which == names_field:
        index = {n: i for i, n in enumerate(attribute_names)}
        for i, name in enumerate(getattr(msg, names_field).names):
            if name not in index:
                raise InvalidRequest(f"{names_field}.names[{i}]", f"unknown attribute {name!r}")
            out[index[name]] = 1.0
        return out
    flags = list(getattr(msg, flags_field).flags)
    if len(flags) != len(attribute_names):
        raise InvalidRequest(f"{flags_field}.flags", f"{len(flags)} values, expected {len(attribute_names)}")
    for i, v in enumerate(flags):
        if v not in (0.0, 1.0):
            raise InvalidRequest(f"{flags_field}.flags[{i}]", f"must be 0 or 1, got {v}")
    return np.asarray(flags, np.float32)


def image_sample_request_from_proto(request: pb.PredictImagesRequest, attribute_names: list[str],
                                    methods: list[str], limits: Settings) -> ImageSampleRequest:
    flags = _flags(request, "names", "flags", attribute_names, "attributes")
    if not 1 <= request.num_samples <= limits.max_samples:
        raise InvalidRequest("num_samples", f"{request.num_samples}; must be 1 to {limits.max_samples}")
    method = request.method or None
    if method is not None and method not in methods:
        raise InvalidRequest("method", f"unknown method {method!r}; one of {methods}")
    return ImageSampleRequest(flags, int(request.num_samples), method, int(request.seed))


def decode_image(data: bytes, limits: Settings, field: str = "image") -> np.ndarray:
    """PNG/JPEG bytes -> (3, 64, 64) float32 in [0, 1]; refuses empty, oversized and undecodable data."""
    if not data:
        raise InvalidRequest(field, "empty")
    if len(data) > limits.max_image_bytes:
        raise InvalidRequest(field, f"{len(data)} bytes exceed the limit {limits.max_image_bytes}")
    try:
        with Image.open(io.BytesIO(data)) as img:
            if img.format not in ("PNG", "JPEG"):
                raise InvalidRequest(field, f"format {img.format} is not PNG or JPEG")
            if max(img.size) > MAX_IMAGE_SIDE:
                raise InvalidRequest(field, f"{img.size[0]}x{img.size[1]} pixels exceed {MAX_IMAGE_SIDE}")
            rgb = img.convert("RGB").resize((IMAGE_SIZE, IMAGE_SIZE), Image.Resampling.BILINEAR)
    except InvalidRequest:
        raise
    except Exception as exc:  # PIL raises many types on corrupt data
        raise InvalidRequest(field, f"undecodable image ({type(exc).__name__}: {exc})") from exc
    return np.asarray(rgb, np.float32).transpose(2, 0, 1) / 255.0


def image_reconstruct_request_from_proto(request: pb.ReconstructImagesRequest, attribute_names: list[str],
                                         limits: Settings) -> ImageReconstructRequest:
    flags = _flags(request, "names", "flags", attribute_names, "attributes")
    return ImageReconstructRequest(decode_image(request.image, limits), flags)


def encode_png(image_chw: np.ndarray) -> bytes:
    """(3, H, W) uint8 -> PNG bytes (deterministic)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image_chw.transpose(1, 2, 0))).save(buf, format="PNG")
    return buf.getvalue()


def image_response_to_proto(resp: ImageResponse) -> pb.PredictImagesResponse:
    return pb.PredictImagesResponse(
        images_png=[encode_png(im) for im in resp.images], method=resp.method, model=_model_to_proto(resp.model),
        timing=_timing_to_proto(resp.timing), flags=[float(f) for f in resp.flags],
    )


def image_reconstruct_response_to_proto(resp: ImageResponse) -> pb.ReconstructImagesResponse:
    return pb.ReconstructImagesResponse(image_png=encode_png(resp.images[0]), method=resp.method,
                                        model=_model_to_proto(resp.model), timing=_timing_to_proto(resp.timing))


# ---------------------------------------------------------------- JSON (REST)


def proto_from_json(data: dict, message_type: type[Message]) -> Message:
    """Parse a JSON dict (proto field names) into `message_type`; errors name the field."""
    try:
        return json_format.ParseDict(data, message_type(), ignore_unknown_fields=False)
    except json_format.ParseError as exc:
        raise InvalidRequest("body", str(exc)) from exc


def proto_to_json(msg: Message) -> dict:
    return json_format.MessageToDict(msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)
