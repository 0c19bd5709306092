"""The model side of trajectory serving: a world-frame scene in, world-frame weighted modes out.

The service (service/predictor.py) imports trajectory code only from here (plus model.bundle and model.types);
this module owns everything between a validated scene and the response numbers, in three stages so that the
service can batch the middle one across requests (kserve's preprocess / predict / postprocess):

1. `scene_samples`: agent histories + targets + map (+ ground-truth futures for Reconstruct) -> the model's
   agent-centric sample arrays (model.data.scene.build_samples, world -> agent frame p' = R (p - p0)).
2. the forward pass of a padded TrajectoryBatch (`TrajectoryPredictor.predict` / `.reconstruct`), whose
   ModePrediction `modes_to_numpy` turns into float64 arrays per request.
3. `scene_modes`: modes sorted by decreasing probability, the agent -> world transform p = R^T p' + p0 (the inverse
   of stage 1), and for Reconstruct the metrics against the future (model.metrics: minADE, minFDE, path NLL).

`TrajectoryPredictor.predict_scene` runs the three stages for one scene without a batcher (tests, scripts).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from model.data.batch import AGENT_TYPES, ARRAY_FIELDS, MAP_TYPES, SampleConfig, TrajectoryBatch, empty_arrays
from model.data.features import AGENT_TYPE_INDEX, VEHICLE_TYPES, future_features
from model.data.lanelet2 import read_map
from model.data.scene import AgentHistory, MapPolylines, build_samples
from model.metrics import min_ade, min_fde, path_mixture_nll
from model.types import AgentFuture, AgentModes, ModePrediction

__all__ = [
    "AGENT_TYPES", "AGENT_TYPE_INDEX", "ARRAY_FIELDS", "MAP_TYPES", "VEHICLE_TYPES", "AgentFuture", "AgentHistory",
    "AgentModes", "MapPolylines", "SampleConfig", "TrajectoryBatch", "agent_type_names", "load_maps",
    "modes_to_numpy", "scene_modes", "scene_samples", "synthetic_samples", "to_world_frame",
]


def agent_type_names() -> list[str]:
    """Every agent_type string a scene may use (INTERACTION names and the model's own classes), sorted."""
    return sorted(set(AGENT_TYPE_INDEX) | set(AGENT_TYPES))


def load_maps(paths: list[Path]) -> dict[str, MapPolylines]:
    """Lanelet2 maps loaded once at start; the map id is the file stem."""
    maps: dict[str, MapPolylines] = {}
    for path in paths:
        maps[Path(path).stem] = read_map(path).polylines
    return maps


# ---------------------------------------------------------------- stage 1: scene -> samples


def scene_samples(cfg: SampleConfig, agents: list[AgentHistory], target_ids: list[str],
                  map_polylines: MapPolylines | None, futures: dict[str, AgentFuture] | None = None
                  ) -> dict[str, np.ndarray]:
    """Agent-centric samples (B = len(target_ids)) of a world-frame scene; with `futures`, the fut_* fields too.

    Raises ValueError (naming the agent and field) when the scene cannot be turned into samples.
    """
    arrays = build_samples(agents, target_ids, map_polylines, cfg)
    if futures is not None:
        fut = [futures[t] for t in target_ids]
        lengths = arrays["size"][:, 0].astype(np.float64)
        arrays.update(future_features(
            np.stack([f.xy_m for f in fut]), np.stack([f.yaw_rad for f in fut]), np.stack([f.mask for f in fut]),
            arrays["origin_xy"], arrays["origin_yaw"], arrays["speed"].astype(np.float64), lengths, cfg.dt_s,
        ))
    return arrays


def synthetic_samples(cfg: SampleConfig, batch: int, neighbours: int, segments: int, with_future: bool = False
                      ) -> dict[str, np.ndarray]:
    """A plausible straight-driving sample with `neighbours` neighbours and `segments` map segments (warm-up)."""
    a = empty_arrays(cfg, batch)
    H = cfg.history_frames
    t = np.arange(-(H - 1), 1) * cfg.dt_s
    a["hist_xy"][:, :, 0] = 10.0 * t
    a["hist_speed"][:] = 10.0
    a["hist_mask"][:] = True
    a["size"][:] = (4.5, 1.8)
    a["speed"][:] = 10.0
    n, p = neighbours, segments
    a["neigh_xy"][:, :n, :, 0] = 10.0 * t + 20.0
    a["neigh_mask"][:, :n] = True
    a["neigh_size"][:, :n] = (4.5, 1.8)
    a["map_xy"][:, :p, :, 0] = np.linspace(-20, 20, cfg.segment_points)
    a["map_mask"][:, :p] = True
    if with_future:
        a["fut_xy"][:, :, 0] = 10.0 * cfg.dt_s * np.arange(1, cfg.future_frames + 1)
        a["fut_mask"][:] = True
    return a


# ---------------------------------------------------------------- stage 2: the forward's output


def modes_to_numpy(pred: ModePrediction) -> dict[str, np.ndarray | str]:
    """A ModePrediction (any device) as float64 numpy arrays: xy (B, M, T, 2), yaw (B, M, T), cov, prob (B, M)."""
    return {
        "xy": pred.xy.detach().cpu().double().numpy(), "yaw": pred.yaw.detach().cpu().double().numpy(),
        "cov": pred.cov.detach().cpu().double().numpy(), "prob": pred.prob.detach().cpu().double().numpy(),
        "method": pred.method,
    }


# ---------------------------------------------------------------- stage 3: modes -> world frame (+ metrics)


def to_world_frame(xy: np.ndarray, yaw: np.ndarray, cov: np.ndarray, origin_xy: np.ndarray, origin_yaw: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Agent-frame modes -> world frame: p = R^T p' + p0, the inverse of model.data.features' R = [[c, s], [-s, c]].

    xy (M, T, 2) m, yaw (M, T) rad relative to the t0 yaw, cov (M, T, 2, 2) m^2 -> the same in the world frame
    (yaw wrapped to [-pi, pi), cov rotated R^T S R).
    """
    c, s = math.cos(origin_yaw), math.sin(origin_yaw)
    rot = np.array([[c, -s], [s, c]])  # agent -> world
    xy_w = xy @ rot.T + origin_xy  # (M, T, 2)
    yaw_w = (yaw + origin_yaw + np.pi) % (2 * np.pi) - np.pi
    cov_w = rot @ cov @ rot.T  # (M, T, 2, 2)
    return xy_w, yaw_w, cov_w


def reconstruction_metrics(xy: np.ndarray, cov: np.ndarray, prob: np.ndarray, fut_xy: np.ndarray,
                           fut_mask: np.ndarray) -> dict[str, float]:
    """minADE, minFDE (m) and the path mixture NLL (nats per step) of one target, all in one frame (model.metrics).

    xy (M, T, 2), cov (M, T, 2, 2), prob (M,), fut_xy (T, 2), fut_mask (T,) bool.
    """
    pred, gt = torch.from_numpy(xy)[None], torch.from_numpy(np.asarray(fut_xy, np.float64))[None]
    mask = torch.from_numpy(np.asarray(fut_mask, bool))[None]
    if not bool(mask.any()):
        return {"min_ade_m": math.nan, "min_fde_m": math.nan, "nll": math.nan}
    nll = path_mixture_nll(pred, torch.from_numpy(cov)[None], torch.from_numpy(prob)[None], gt, mask)
    return {"min_ade_m": float(min_ade(pred, gt, mask)[0]), "min_fde_m": float(min_fde(pred, gt, mask)[0]),
            "nll": float(nll[0])}


def scene_modes(samples: dict[str, np.ndarray], pred: dict[str, np.ndarray | str], target_ids: list[str],
                with_metrics: bool = False) -> list[AgentModes]:
    """Per target, in order: modes sorted by decreasing probability (stable), in the world frame; modes of weight 0
    (the freed slots of inference.merge_radius_m, model.trajectory.mode_merge) are dropped.

    samples: stage 1's arrays of these targets; pred: `modes_to_numpy` of their forward (B = len(target_ids)).
    with_metrics (Reconstruct): minADE / minFDE / NLL against samples' fut_xy, computed in the agent frame.
    """
    agents = []
    for b, agent_id in enumerate(target_ids):
        order = np.argsort(-pred["prob"][b], kind="stable")
        order = order[: max(1, int(np.count_nonzero(pred["prob"][b] > 0)))]  # weight-0 slots: merged copies
        xy, yaw, cov, prob = pred["xy"][b][order], pred["yaw"][b][order], pred["cov"][b][order], pred["prob"][b][order]
        scores = None
        if with_metrics:
            scores = reconstruction_metrics(xy, cov, prob, samples["fut_xy"][b].astype(np.float64),
                                            samples["fut_mask"][b])
        xy_w, yaw_w, cov_w = to_world_frame(xy, yaw, cov, samples["origin_xy"][b], float(samples["origin_yaw"][b]))
        agents.append(AgentModes(agent_id, prob, xy_w, yaw_w, cov_w, scores))
    return agents
