"""Autoware's perception messages <-> cuae-serve scenes and responses (pure Python, no ROS install needed).

Messages are the plain-data form of `autoware_perception_msgs` (what `rosidl_runtime_py.message_to_ordereddict`
gives, or `ros2 topic echo --json`): dicts with the messages' field names and types.

Input, `TrackedObjects` (a history of them, oldest first, one per model step):
  header {stamp {sec, nanosec}, frame_id}, objects[] {object_id {uuid: 16 bytes}, existence_probability,
  classification[] {label, probability}, kinematics {pose_with_covariance {pose {position {x, y, z},
  orientation {x, y, z, w}}, covariance[36]}, twist_with_covariance {twist {linear, angular}, covariance[36]},
  orientation_availability, is_stationary}, shape {type, footprint, dimensions {x, y, z}}}.
Output, `PredictedObjects`:
  header (the newest input's), objects[] {object_id, existence_probability, classification, shape,
  kinematics {initial_pose_with_covariance, initial_twist_with_covariance, initial_acceleration_with_covariance,
  predicted_paths[] {path[] (geometry_msgs/Pose), time_step {sec, nanosec}, confidence}}}.

Frame and time conventions:
- Every pose is in the header's frame_id, which must be the same in the whole history (Autoware's tracker
  publishes in `map`); the scene is sent in that frame and the predicted paths come back in it. z is kept from the
  newest pose (the model is planar).
- The newest message's header.stamp is the scene's current time (t_s = 0); an older message at stamp s gives
  states at t_s = (s - newest) in seconds, computed from integer nanoseconds. Messages must be one model step
  apart (ModelInfo.dt_s, 0.1 s for the INTERACTION models) within the server's grid tolerance; only the newest
  `history_frames` are used.
- heading = yaw of the pose's orientation quaternion; speed = |twist.linear| (Autoware's twist is in the object's
  own frame, x forward); length, width = shape.dimensions.x, .y.
- agent_id = the object's UUID as 32 lowercase hex digits; agent_type from the most probable classification
  label (CAR car, TRUCK/TRAILER truck, BUS bus, MOTORCYCLE motorcycle, BICYCLE bicycle, PEDESTRIAN pedestrian,
  UNKNOWN unknown).
- A predicted path starts at the object's current pose (t = 0) followed by the model's points at time_step,
  2 time_step, ... (Autoware's convention); confidence = the mode's probability, time_step = response.time_step_s.
  Path orientations are the predicted headings as yaw-only quaternions.
clients/cpp/include/cuae/autoware.h does the same mapping on plain C++ structs; both must agree (tested).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from cuae_proto.v1 import predictor_pb2 as pb

# autoware_perception_msgs/ObjectClassification labels
LABELS = {0: "UNKNOWN", 1: "CAR", 2: "TRUCK", 3: "BUS", 4: "TRAILER", 5: "MOTORCYCLE", 6: "BICYCLE", 7: "PEDESTRIAN"}
LABEL_TO_AGENT_TYPE = {0: "unknown", 1: "car", 2: "truck", 3: "bus", 4: "truck", 5: "motorcycle", 6: "bicycle",
                       7: "pedestrian"}


class AutowareMessageError(ValueError):
    """A message that does not have the field or value the mapping needs; the message names the field path."""


def _get(msg: Any, key: str, where: str) -> Any:
    if not isinstance(msg, Mapping) or key not in msg:
        raise AutowareMessageError(f"{where}.{key}: missing")
    return msg[key]


def _number(msg: Any, key: str, where: str) -> float:
    value = _get(msg, key, where)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise AutowareMessageError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def stamp_ns(header: Mapping, where: str = "header") -> int:
    stamp = _get(header, "stamp", where)
    sec, nanosec = _get(stamp, "sec", f"{where}.stamp"), _get(stamp, "nanosec", f"{where}.stamp")
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (sec, nanosec)) or not 0 <= nanosec < 10**9:
        raise AutowareMessageError(f"{where}.stamp: sec and nanosec must be integers, 0 <= nanosec < 1e9")
    return sec * 1_000_000_000 + nanosec


def uuid_hex(object_id: Mapping, where: str) -> str:
    raw = _get(object_id, "uuid", where)
    if not isinstance(raw, Sequence) or len(raw) != 16 or not all(isinstance(b, int) and 0 <= b < 256 for b in raw):
        raise AutowareMessageError(f"{where}.uuid: expected 16 bytes")
    return bytes(raw).hex()


def yaw_of(q: Mapping, where: str) -> float:
    x, y, z, w = (_number(q, k, where) for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_of_yaw(yaw_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}


def agent_type_of(classification: Sequence[Mapping], where: str) -> str:
    if not classification:
        return "unknown"
    best = max(range(len(classification)), key=lambda i: _number(classification[i], "probability",
                                                                    f"{where}[{i}]"))
    label = _get(classification[best], "label", f"{where}[{best}]")
    if label not in LABEL_TO_AGENT_TYPE:
        raise AutowareMessageError(f"{where}[{best}].label: unknown label {label!r} (0..7)")
    return LABEL_TO_AGENT_TYPE[label]


def _state(obj: Mapping, t_s: float, where: str) -> tuple[pb.AgentState, float, float, str]:
    kin = _get(obj, "kinematics", where)
    pose = _get(_get(kin, "pose_with_covariance", f"{where}.kinematics"), "pose",
                f"{where}.kinematics.pose_with_covariance")
    pw = f"{where}.kinematics.pose_with_covariance.pose"
    pos = _get(pose, "position", pw)
    twist = _get(_get(kin, "twist_with_covariance", f"{where}.kinematics"), "twist",
                 f"{where}.kinematics.twist_with_covariance")
    lin = _get(twist, "linear", f"{where}.kinematics.twist_with_covariance.twist")
    tw = f"{where}.kinematics.twist_with_covariance.twist.linear"
    vx, vy = _number(lin, "x", tw), _number(lin, "y", tw)
    speed = math.sqrt(vx * vx + vy * vy)  # not math.hypot: the C++ mapping computes the same correctly rounded sqrt
    dims = _get(_get(obj, "shape", where), "dimensions", f"{where}.shape")
    state = pb.AgentState(t_s=t_s, x_m=_number(pos, "x", f"{pw}.position"), y_m=_number(pos, "y", f"{pw}.position"),
                          heading_rad=yaw_of(_get(pose, "orientation", pw), f"{pw}.orientation"), speed_mps=speed)
    agent_type = agent_type_of(_get(obj, "classification", where), f"{where}.classification")
    return state, _number(dims, "x", f"{where}.shape.dimensions"), _number(dims, "y", f"{where}.shape.dimensions"), \
        agent_type


def scene_from_tracked_objects(history: Sequence[Mapping], history_frames: int = 10, map_id: str | None = None,
                               seq: int = 0) -> pb.Scene:
    """A history of TrackedObjects messages (oldest first) -> a proto Scene (targets: objects seen now)."""
    if not history:
        raise AutowareMessageError("tracked_objects: empty history")
    used = list(history)[-history_frames:]
    offset = len(history) - len(used)
    newest = used[-1]
    now_ns = stamp_ns(_get(newest, "header", f"tracked_objects[{len(history) - 1}]"),
                      f"tracked_objects[{len(history) - 1}].header")
    frame = _get(_get(newest, "header", "tracked_objects[-1]"), "frame_id", "tracked_objects[-1].header")
    agents: dict[str, pb.Agent] = {}
    for k, msg in enumerate(used):
        where = f"tracked_objects[{offset + k}]"
        header = _get(msg, "header", where)
        if _get(header, "frame_id", f"{where}.header") != frame:
            raise AutowareMessageError(f"{where}.header.frame_id: {header['frame_id']!r}, expected {frame!r} "
                                       "(one frame for the whole history)")
        t_ns = stamp_ns(header, f"{where}.header")
        if t_ns > now_ns:
            raise AutowareMessageError(f"{where}.header.stamp: after the newest message's; send oldest first")
        t_s = (t_ns - now_ns) / 1e9
        for i, obj in enumerate(_get(msg, "objects", where)):
            ow = f"{where}.objects[{i}]"
            agent_id = uuid_hex(_get(obj, "object_id", ow), f"{ow}.object_id")
            state, length, width, agent_type = _state(obj, t_s, ow)
            agent = agents.get(agent_id)
            if agent is None:
                agent = agents[agent_id] = pb.Agent(agent_id=agent_id, agent_type=agent_type)
            agent.length_m, agent.width_m, agent.agent_type = length, width, agent_type  # newest wins
            agent.states.append(state)
    scene = pb.Scene(header=pb.Header(stamp_ns=now_ns, frame_id=frame, seq=seq), scene_id=f"autoware@{now_ns}",
                     agents=list(agents.values()))
    if map_id is not None:
        scene.map.map_id = map_id
    return scene


def _duration(seconds: float) -> dict[str, int]:
    ns = round(seconds * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def predicted_objects(response: pb.PredictTrajectoriesResponse, newest: Mapping) -> dict[str, Any]:
    """A response to the scene of `newest` (the last TrackedObjects of the history) -> a PredictedObjects dict."""
    by_id = {uuid_hex(o["object_id"], f"objects[{i}].object_id"): o for i, o in enumerate(newest["objects"])}
    zero6 = [0.0] * 36
    objects = []
    for agent in response.agents:
        tracked = by_id.get(agent.agent_id)
        if tracked is None:
            raise AutowareMessageError(f"response.agents: {agent.agent_id!r} is not an object of the newest message")
        kin = tracked["kinematics"]
        pose = kin["pose_with_covariance"]["pose"]
        z = float(pose["position"].get("z", 0.0))
        paths = []
        for mode in agent.modes:
            path = [pose] + [{"position": {"x": p.x_m, "y": p.y_m, "z": z}, "orientation": quaternion_of_yaw(
                p.heading_rad)} for p in mode.points]
            paths.append({"path": path, "time_step": _duration(response.time_step_s),
                          "confidence": mode.probability})
        objects.append({
            "object_id": tracked["object_id"], "existence_probability": tracked.get("existence_probability", 1.0),
            "classification": tracked["classification"], "shape": tracked["shape"],
            "kinematics": {
                "initial_pose_with_covariance": kin["pose_with_covariance"],
                "initial_twist_with_covariance": kin["twist_with_covariance"],
                "initial_acceleration_with_covariance": kin.get(
                    "acceleration_with_covariance",
                    {"accel": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                     "covariance": zero6}),
                "predicted_paths": paths,
            },
        })
    return {"header": newest["header"], "objects": objects}


def tracked_objects_history(doc: Any) -> list[Mapping]:
    """The history in an --autoware-json document: a list of TrackedObjects, or {"tracked_objects": [...]}."""
    if isinstance(doc, Mapping) and "tracked_objects" in doc:
        doc = doc["tracked_objects"]
    elif isinstance(doc, Mapping) and "objects" in doc:
        doc = [doc]
    if not isinstance(doc, list) or not doc:
        raise AutowareMessageError("tracked_objects: expected a non-empty list of TrackedObjects messages")
    return doc
