"""Transport-free request and response types of the service (what convert.py builds from proto or JSON).

Positions in responses are in the scene's (world) frame; arrays are numpy, shapes in the comments
(M modes, T future steps, F future frames of the sample config, n images).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.trajectory.serving import AgentFuture, AgentHistory, AgentModes, MapPolylines

__all__ = ["AgentFuture", "AgentModes", "Header", "ImageReconstructRequest", "ImageResponse", "ImageSampleRequest",
           "Timing", "TrajectoryRequest", "TrajectoryResponse"]


@dataclass(frozen=True)
class Header:
    stamp_ns: int = 0
    frame_id: str = ""
    seq: int = 0


@dataclass
class TrajectoryRequest:
    header: Header
    scene_id: str
    agents: list[AgentHistory]
    target_ids: list[str]
    map_polylines: MapPolylines | None
    futures: dict[str, AgentFuture] | None = None  # Reconstruct only: target id -> future


@dataclass(frozen=True)
class Timing:
    queue_us: int
    compute_us: int
    total_us: int
    batch_size: int
    bucket: str


@dataclass
class TrajectoryResponse:
    header: Header
    scene_id: str
    agents: list[AgentModes]
    method: str
    model: dict[str, str]
    timing: Timing
    dt_s: float
    mean_metrics: dict[str, float] | None = None


@dataclass
class ImageSampleRequest:
    flags: np.ndarray  # (40,) float32 in {0, 1}
    num_samples: int
    method: str | None
    seed: int = 0


@dataclass
class ImageReconstructRequest:
    image: np.ndarray  # (3, 64, 64) float32 in [0, 1]
    flags: np.ndarray  # (40,)


@dataclass
class ImageResponse:
    images: np.ndarray  # (n, 3, 64, 64) uint8
    method: str
    model: dict[str, str]
    timing: Timing
    flags: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
