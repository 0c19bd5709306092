"""ETH/UCY pedestrian text tracks: whitespace-separated `frame agent_id x y` rows, no header.

Frame ids advance in steps of 10 at 2.5 Hz (dt 0.4 s); the common protocol observes 8 frames and predicts 12.
Tracks become a `Recording` (frame index = frame_id / frame_step, velocities by central differences, yaw from the
direction of motion), so the INTERACTION sample machinery applies unchanged with `ETH_UCY_CONFIG`; every
pedestrian is a target. Bad rows raise `TrackError` naming the file and line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from model.data.batch import SampleConfig
from model.data.interaction import Recording, TrackError, _to_recording

ETH_UCY_CONFIG = SampleConfig(history_frames=8, future_frames=12, dt_s=0.4, max_neighbours=64,
                              neighbour_radius_m=100.0, stride=1)
ETH_FRAME_STEP = 10


def _parse(path: Path, frame_step: int) -> np.ndarray:
    """(R, 5) float64 rows (frame index, agent id, x, y, line)."""
    rows = []
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackError(f"{path}: cannot read ({exc})") from None
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 4:
            raise TrackError(f"{path}:{lineno}: expected 4 fields 'frame agent_id x y', got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise TrackError(f"{path}:{lineno}: non-numeric field in {line.strip()!r}") from None
        if not all(np.isfinite(vals)):
            raise TrackError(f"{path}:{lineno}: NaN or infinite value")
        frame, agent = vals[0], vals[1]
        if frame != round(frame) or agent != round(agent):
            raise TrackError(f"{path}:{lineno}: frame and agent_id must be integers")
        if round(frame) % frame_step:
            raise TrackError(f"{path}:{lineno}: frame {int(frame)} is not a multiple of the frame step {frame_step}")
        rows.append((round(frame) // frame_step, round(agent), vals[2], vals[3], lineno))
    if not rows:
        raise TrackError(f"{path}: no rows")
    return np.asarray(rows, dtype=np.float64)


def read_eth_ucy(path: str | Path, frame_step: int = ETH_FRAME_STEP, dt_s: float = 0.4) -> Recording:
    """Read one ETH/UCY text file into a Recording (layout "eth_ucy", all agents pedestrians)."""
    path = Path(path)
    a = _parse(path, frame_step)
    order = np.lexsort((a[:, 0], a[:, 1]))
    a = a[order]
    agent, frame = a[:, 1].astype(np.int64), a[:, 0].astype(np.int64)
    vel = np.zeros((len(a), 2))
    same_prev = np.r_[False, (agent[1:] == agent[:-1]) & (frame[1:] - frame[:-1] == 1)]
    same_next = np.r_[same_prev[1:], False]
    xy = a[:, 2:4]
    prev = np.where(same_prev[:, None], np.roll(xy, 1, axis=0), xy)
    nxt = np.where(same_next[:, None], np.roll(xy, -1, axis=0), xy)
    span = (same_prev.astype(float) + same_next.astype(float))[:, None] * dt_s
    vel = np.where(span > 0, (nxt - prev) / np.where(span > 0, span, 1.0), 0.0)
    df = pd.DataFrame({
        "case": np.zeros(len(a), np.int64), "track": agent.astype(str), "frame": frame,
        "type": "pedestrian", "x": xy[:, 0], "y": xy[:, 1], "vx": vel[:, 0], "vy": vel[:, 1],
        "psi": np.nan, "length": np.nan, "width": np.nan, "line": a[:, 4].astype(np.int64), "src": str(path),
    })
    rec = _to_recording(path, "eth_ucy", df)
    rec.scenario = path.stem
    return rec


def eth_ucy_samples(path: str | Path, cfg: SampleConfig = ETH_UCY_CONFIG):
    """Every pedestrian window of one file: (arrays per batch field, meta), no map."""
    from model.data.cache import recording_samples

    rec = read_eth_ucy(path, dt_s=cfg.dt_s)
    return recording_samples(rec, None, cfg, targets=np.ones(rec.num_tracks, bool))
