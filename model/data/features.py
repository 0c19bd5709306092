"""Agent-centric feature maths shared by serving (`scene.build_samples`) and the cache (futures).

Frame (reference implementation section 6.6): origin at the target's position at t0, x along its yaw at t0;
p' = R(psi) (p - p0) with R = [[c, s], [-s, c]]; yaws relative and wrapped to [-pi, pi); velocities rotated.
Actions come from the exact discrete inverse of the kinematic bicycle model (`model.kinematics.inverse_actions`),
always computed on agent-frame positions, so that `rollout(fut_actions, speed, length)` lands on `fut_xy`.
"""

from __future__ import annotations

import numpy as np

from model.data.batch import AGENT_TYPES
from model.kinematics import inverse_actions

# INTERACTION agent_type strings -> AGENT_TYPES index
AGENT_TYPE_INDEX: dict[str, int] = {
    "car": AGENT_TYPES.index("car"),
    "truck": AGENT_TYPES.index("truck_bus"),
    "bus": AGENT_TYPES.index("truck_bus"),
    "truck_bus": AGENT_TYPES.index("truck_bus"),
    "motorcycle": AGENT_TYPES.index("motorcycle"),
    "bicycle": AGENT_TYPES.index("bicycle"),
    "pedestrian/bicycle": AGENT_TYPES.index("bicycle"),
    "pedestrian": AGENT_TYPES.index("pedestrian"),
    "unknown": AGENT_TYPES.index("unknown"),
}
# types that are prediction targets (vehicles); the rest are neighbours only
VEHICLE_TYPES = frozenset({"car", "truck", "bus", "truck_bus", "motorcycle"})


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def rotation(yaw_rad: np.ndarray) -> np.ndarray:
    """(B,) yaw -> (B, 2, 2) world-to-agent rotation R = [[c, s], [-s, c]]."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def to_agent_frame(xy_world: np.ndarray, origin_xy: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Positions (B, ..., 2) world -> agent frame of each of the B targets (origin (B, 2), rot (B, 2, 2))."""
    lead = (slice(None),) + (None,) * (xy_world.ndim - 2)
    d = xy_world - origin_xy[lead]
    return np.einsum("bij,b...j->b...i", rot, d)


def rotate(vec_world: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Vectors (B, ..., 2) world -> agent frame orientation (no translation)."""
    return np.einsum("bij,b...j->b...i", rot, vec_world)


def fill_gaps(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Replace masked entries along axis 1 by the nearest valid one (forward, then backward). values (B, T, ...)."""
    out = values.copy()
    B, T = mask.shape
    idx = np.where(mask, np.arange(T)[None], -1)
    idx = np.maximum.accumulate(idx, axis=1)  # last valid at or before t
    first = np.argmax(mask, axis=1)  # first valid
    idx = np.where(idx < 0, first[:, None], idx)
    return out[np.arange(B)[:, None], idx]


def history_actions(hist_xy: np.ndarray, hist_yaw: np.ndarray, hist_speed: np.ndarray, hist_mask: np.ndarray,
                    length_m: np.ndarray, dt_s: float) -> np.ndarray:
    """(B, H-1, 2) actions between consecutive history frames (agent frame); zero where either frame is missing."""
    xy = fill_gaps(hist_xy, hist_mask)
    yaw0 = fill_gaps(hist_yaw, hist_mask)[:, 0]
    speed0 = fill_gaps(hist_speed, hist_mask)[:, 0]
    actions = inverse_actions(xy, yaw0, speed0, length_m, dt_s)
    both = hist_mask[:, 1:] & hist_mask[:, :-1]
    return np.where(both[..., None], actions, 0.0).astype(np.float32)


def future_features(fut_xy_world: np.ndarray, fut_yaw_world: np.ndarray, fut_mask: np.ndarray,
                    origin_xy: np.ndarray, origin_yaw: np.ndarray, speed_mps: np.ndarray, length_m: np.ndarray,
                    dt_s: float) -> dict[str, np.ndarray]:
    """Ground-truth future in the agent frame plus its actions.

    Args:
        fut_xy_world: (B, F, 2) m; fut_yaw_world: (B, F) rad; fut_mask: (B, F) bool;
        origin_xy (B, 2), origin_yaw (B,): the t0 pose; speed_mps (B,): speed at t0; length_m (B,).
    Returns:
        fut_xy (B, F, 2), fut_yaw (B, F), fut_actions (B, F, 2) (action k moves t0+k to t0+k+1), fut_mask (B, F).
    """
    rot = rotation(origin_yaw)
    fut_xy = to_agent_frame(fut_xy_world, origin_xy, rot)
    fut_yaw = wrap_angle(fut_yaw_world - origin_yaw[:, None])
    start = np.zeros((len(fut_xy), 1, 2))
    path = np.concatenate([start, fill_gaps(fut_xy, fut_mask) if fut_mask.any() else fut_xy], axis=1)
    actions = inverse_actions(path, np.zeros(len(fut_xy)), speed_mps, length_m, dt_s)
    valid = np.cumprod(fut_mask, axis=1).astype(bool)  # actions are only meaningful up to the first gap
    return {
        "fut_xy": np.where(fut_mask[..., None], fut_xy, 0.0).astype(np.float32),
        "fut_yaw": np.where(fut_mask, fut_yaw, 0.0).astype(np.float32),
        "fut_actions": np.where(valid[..., None], actions, 0.0).astype(np.float32),
        "fut_mask": fut_mask.astype(bool),
    }
