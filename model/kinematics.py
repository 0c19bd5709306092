"""Kinematic bicycle model (reference implementation section 6.5): the decoder's action space.

State layout (agent frame): X, Y in m; YAW in rad; SPEED in m/s (may become negative: no clamps, as the authors).
Control layout: ACCEL in m/s^2, STEER (front-wheel steering angle delta) in rad.
lf = lr = length / 2 (the vehicle length is the wheelbase); slip angle beta = atan(tan(delta) * lr / (lf + lr)).
Explicit Euler with dt_s = 0.1: output step k is the state after action k (aligned with t0 + dt*(k+1)).

`inverse_actions` turns an observed track into actions that the forward model unrolls back onto the same positions.
The authors derive steering from the yaw rate and speed (their section 6.5 formula); that formula does not reproduce
the positions, so we invert the discrete model exactly instead: at each step the slip angle aims the model's heading
at the next observed position and the acceleration sets the next model speed to the length of the next displacement
(negative when the car moves backwards). Errors therefore do not accumulate.
"""

from __future__ import annotations

import numpy as np
import torch

# state indices
X, Y, YAW, SPEED = 0, 1, 2, 3
# control indices
ACCEL, STEER = 0, 1

# decoder action bounds for INTERACTION (reference section 6.4)
MAX_ACCEL_MPS2 = 18.45537813386247
MAX_STEER_RAD = float(np.pi / 4)


def slip_angle(steer_rad: torch.Tensor) -> torch.Tensor:
    """beta = atan(tan(delta) / 2) for lf = lr."""
    return torch.atan(torch.tan(steer_rad) * 0.5)


def step(state: torch.Tensor, control: torch.Tensor, length_m: torch.Tensor, dt_s: float) -> torch.Tensor:
    """One Euler step. state (..., 4), control (..., 2), length_m (...) -> next state (..., 4)."""
    x, y, yaw, v = state.unbind(-1)
    accel, steer = control.unbind(-1)
    beta = slip_angle(steer)
    lr = 0.5 * length_m
    nx = x + v * torch.cos(yaw + beta) * dt_s
    ny = y + v * torch.sin(yaw + beta) * dt_s
    nyaw = yaw + v * torch.sin(beta) / lr * dt_s
    nv = v + accel * dt_s
    return torch.stack([nx, ny, nyaw, nv], dim=-1)


def rollout(
    actions: torch.Tensor, speed0_mps: torch.Tensor, length_m: torch.Tensor, dt_s: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unroll actions from the origin of the agent frame (x = y = yaw = 0).

    Args:
        actions: (..., T, 2) acceleration m/s^2 and steering rad.
        speed0_mps: (...) speed at t0.
        length_m: (...) vehicle length (clamped to >= 0.5 m to keep lr away from zero).
    Returns:
        xy (..., T, 2) m, yaw (..., T) rad, speed (..., T) m/s: the states after each action.
    """
    lead = actions.shape[:-2]
    length = length_m.expand(lead).clamp(min=0.5)
    zeros = torch.zeros(lead, dtype=actions.dtype, device=actions.device)
    state = torch.stack([zeros, zeros, zeros, speed0_mps.expand(lead).to(actions.dtype)], dim=-1)
    states = []
    for k in range(actions.shape[-2]):
        state = step(state, actions[..., k, :], length, dt_s)
        states.append(state)
    traj = torch.stack(states, dim=-2)  # (..., T, 4)
    return traj[..., :2], traj[..., YAW], traj[..., SPEED]


def rollout_parallel(
    actions: torch.Tensor, speed0_mps: torch.Tensor, length_m: torch.Tensor, dt_s: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """`rollout` without the per-step loop: the same Euler recursion written as three running sums.

    Speed only depends on the accelerations, yaw on speed and steering, position on speed, yaw and steering, so
    v_k = v_0 + sum_{j<k} a_j dt, yaw_k = sum_{j<k} v_j sin(beta_j) / lr dt, xy_{k+1} = xy_k + v_k dt (cos, sin)(yaw_k +
    beta_k). Each running sum is a cumsum over the same increments, added in the same order as the loop, so the
    forward values agree with `rollout` to rounding; the backward is a reversed cumsum instead of a chain of T steps.
    Same arguments and returns as `rollout`.
    """
    lead = actions.shape[:-2]
    length = length_m.expand(lead).clamp(min=0.5)
    accel, steer = actions[..., ACCEL], actions[..., STEER]  # (..., T)
    beta = slip_angle(steer)
    lr = (0.5 * length)[..., None]
    v0 = speed0_mps.expand(lead).to(actions.dtype)[..., None]  # (..., 1)
    speed_after = torch.cumsum(torch.cat([v0, accel * dt_s], -1), -1)  # (..., T+1): v_0 .. v_T
    v = speed_after[..., :-1]  # speed before action k
    yaw_after = torch.cumsum(torch.cat([torch.zeros_like(v0), v * torch.sin(beta) / lr * dt_s], -1), -1)
    heading = yaw_after[..., :-1] + beta  # (..., T)
    x = torch.cumsum(v * torch.cos(heading) * dt_s, -1)
    y = torch.cumsum(v * torch.sin(heading) * dt_s, -1)
    return torch.stack([x, y], -1), yaw_after[..., 1:], speed_after[..., 1:]


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def inverse_actions(
    xy: np.ndarray, yaw0_rad: np.ndarray, speed0_mps: np.ndarray, length_m: np.ndarray, dt_s: float = 0.1
) -> np.ndarray:
    """Actions that make `rollout` reproduce an observed track.

    Args:
        xy: (B, T+1, 2) observed positions; xy[:, 0] is the start state's position.
        yaw0_rad: (B,) yaw at the start; speed0_mps: (B,) speed at the start; length_m: (B,).
    Returns:
        (B, T, 2) float32 actions (acceleration m/s^2, steering rad), not clipped to the decoder bounds.
    """
    xy = np.asarray(xy, dtype=np.float64)
    B, T1, _ = xy.shape
    lr = 0.5 * np.maximum(np.asarray(length_m, dtype=np.float64), 0.5)
    pos = xy[:, 0].copy()
    yaw = np.asarray(yaw0_rad, dtype=np.float64).copy()
    v = np.asarray(speed0_mps, dtype=np.float64).copy()
    actions = np.zeros((B, T1 - 1, 2), dtype=np.float64)
    betas = np.zeros((B, T1 - 1))
    for k in range(T1 - 1):
        d = xy[:, k + 1] - pos
        dist = np.hypot(d[:, 0], d[:, 1])
        moving = (dist > 1e-4) & (np.abs(v) > 1e-4)
        heading = np.arctan2(d[:, 1], d[:, 0])
        # aim the velocity direction (yaw + beta, flipped when reversing) at the next observed point
        beta = _wrap(heading - yaw - np.where(v < 0, np.pi, 0.0))
        beta = np.where(moving, np.clip(beta, -np.pi / 2 + 1e-3, np.pi / 2 - 1e-3), 0.0)
        betas[:, k] = beta
        pos = pos + v[:, None] * dt_s * np.stack([np.cos(yaw + beta), np.sin(yaw + beta)], axis=-1)
        yaw = yaw + v * np.sin(beta) / lr * dt_s
        if k + 2 < T1:  # speed for the next displacement, signed by direction relative to the new yaw
            nd = xy[:, k + 2] - pos
            ndist = np.hypot(nd[:, 0], nd[:, 1])
            forward = np.cos(np.arctan2(nd[:, 1], nd[:, 0]) - yaw) >= 0
            v_next = np.where(forward, ndist, -ndist) / dt_s
        else:
            v_next = v
        actions[:, k, ACCEL] = (v_next - v) / dt_s
        v = v_next
    actions[:, :, STEER] = np.arctan(2.0 * np.tan(betas))
    return actions.astype(np.float32)
