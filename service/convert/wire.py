"""Response modes written straight in the protobuf wire format (one numpy structured array per agent).

`modes_wire(agent, dt_s)` returns the bytes of the `repeated Mode modes = 2` field of an AgentPrediction or
AgentReconstruction; the caller merges them into the message (MergeFromString).
"""

from __future__ import annotations

import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb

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
            raise RuntimeError(f"TrajectoryPoint.{name} is not double field {number}; update service/convert/wire.py")
    prob, points = pb.Mode.DESCRIPTOR.fields_by_name["probability"], pb.Mode.DESCRIPTOR.fields_by_name["points"]
    if (prob.number, prob.type, points.number) != (1, prob.TYPE_DOUBLE, 2):
        raise RuntimeError("Mode is not (double probability = 1, repeated points = 2); update service/convert/wire.py")
    for msg in (pb.AgentPrediction, pb.AgentReconstruction):
        if msg.DESCRIPTOR.fields_by_name["modes"].number != 2:
            raise RuntimeError(f"{msg.DESCRIPTOR.name}.modes is not field 2; update service/convert/wire.py")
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


def modes_wire(agent, dt_s: float) -> bytes:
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
