"""Render one trajectory sample (agent frame) to PNG: map by type, histories, ground truth, predicted modes.

Everything is drawn in the target's t0 frame (metres; the target sits at the origin heading along +x), straight from
the sample arrays of `model.data.batch`, so a wrong picture means a wrong frame or projection upstream.
Predictions (`model.types.ModePrediction` rows, or plain arrays) add the modes, their weights and 2-sigma covariance
ellipses every `ellipse_every` steps.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse, Polygon  # noqa: E402

from model.data.batch import AGENT_TYPES, MAP_TYPES  # noqa: E402

# MAP_TYPES name -> (colour, linestyle, linewidth)
MAP_STYLE: dict[str, tuple[str, str, float]] = {
    "solid": ("#222222", "-", 1.2),
    "dashed": ("#666666", "--", 1.0),
    "virtual": ("#bbbbbb", ":", 0.8),
    "road_border": ("#8b5a2b", "-", 2.0),
    "stop_line": ("#d62728", "-", 2.2),
    "crosswalk": ("#ff9f1c", "-", 1.6),
    "other": ("#9467bd", "-", 0.8),
}
TARGET_COLOUR, NEIGH_COLOUR, GT_COLOUR = "#1f77b4", "#7f7f7f", "#2ca02c"


def _box(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return corners @ np.array([[c, s], [-s, c]]) + [x, y]


def _ellipse(mean: np.ndarray, cov: np.ndarray, colour: str, alpha: float) -> Ellipse:
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 1e-8, None)
    angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(mean, 2 * 2 * np.sqrt(vals[1]), 2 * 2 * np.sqrt(vals[0]), angle=angle, fill=False,
                   edgecolor=colour, alpha=alpha, linewidth=0.8)


def render_sample(sample: dict[str, np.ndarray], out_path: str | Path, title: str = "",
                  pred_xy: np.ndarray | None = None, pred_prob: np.ndarray | None = None,
                  pred_cov: np.ndarray | None = None, view_m: float | None = None, ellipse_every: int = 10) -> Path:
    """Draw one sample (fields without the batch axis) and optional predictions, save a PNG.

    Args:
        sample: one row of the batch layout (hist_xy (H, 2), neigh_xy (N, H, 2), map_xy (P, L, 2), ...).
        pred_xy: (M, T, 2) predicted modes in the same frame; pred_prob (M,); pred_cov (M, T, 2, 2) m^2.
        view_m: half-width of the view; default fits the target, its future and the predictions.
    Returns:
        the PNG path.
    """
    out_path = Path(out_path)
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    _draw_map(ax, sample)
    _draw_neighbours(ax, sample)
    pts = _draw_target(ax, sample)
    if pred_xy is not None:
        _draw_modes(ax, pred_xy, pred_prob, pred_cov, ellipse_every)
        pts.append(pred_xy.reshape(-1, 2))
    _frame(ax, pts, view_m)
    ax.set_title(title or f"speed {float(sample['speed']):.1f} m/s", fontsize=9)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path)
    plt.close(fig)
    return out_path


def _draw_map(ax, sample: dict[str, np.ndarray]) -> None:
    """The map segments, one legend entry per segment type."""
    used_types = set()
    for seg, typ, m in zip(sample["map_xy"], sample["map_type"], sample["map_mask"], strict=True):
        if m.sum() < 2:
            continue
        name = MAP_TYPES[int(typ)]
        colour, ls, lw = MAP_STYLE[name]
        ax.plot(seg[m, 0], seg[m, 1], color=colour, linestyle=ls, linewidth=lw, zorder=1,
                label=name if name not in used_types else None)
        used_types.add(name)


def _draw_neighbours(ax, sample: dict[str, np.ndarray]) -> None:
    """Each neighbour's history, ending in its box (a dot for pedestrians and bicycles)."""
    for xy, yaw, m, size, typ in zip(sample["neigh_xy"], sample["neigh_yaw"], sample["neigh_mask"],
                                     sample["neigh_size"], sample["neigh_type"], strict=True):
        if not m.any():
            continue
        ax.plot(xy[m, 0], xy[m, 1], color=NEIGH_COLOUR, linewidth=1.0, zorder=2)
        last = np.flatnonzero(m)[-1]
        if AGENT_TYPES[int(typ)] in ("pedestrian", "bicycle"):
            ax.plot(*xy[last], "o", color=NEIGH_COLOUR, markersize=4, zorder=3)
        else:
            ax.add_patch(Polygon(_box(*xy[last], yaw[last], *size), closed=True, facecolor="#d9d9d9",
                                 edgecolor=NEIGH_COLOUR, zorder=3))


def _draw_target(ax, sample: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The target's history, box and ground-truth future; returns the points the view must hold."""
    hm = sample["hist_mask"]
    ax.plot(sample["hist_xy"][hm, 0], sample["hist_xy"][hm, 1], color=TARGET_COLOUR, linewidth=2.2, zorder=5,
            label="target history")
    ax.add_patch(Polygon(_box(0.0, 0.0, 0.0, *sample["size"]), closed=True, facecolor="#aec7e8",
                         edgecolor=TARGET_COLOUR, zorder=6))
    fm = sample["fut_mask"]
    if fm.any():
        ax.plot(sample["fut_xy"][fm, 0], sample["fut_xy"][fm, 1], ".-", color=GT_COLOUR, linewidth=1.8,
                markersize=3, zorder=7, label="ground truth")
    return [sample["hist_xy"][hm], sample["fut_xy"][fm]]


def _draw_modes(ax, pred_xy: np.ndarray, pred_prob: np.ndarray | None, pred_cov: np.ndarray | None,
                ellipse_every: int) -> None:
    """The predicted modes, most probable first, line width by weight, with covariance ellipses every few steps."""
    M = len(pred_xy)
    prob = np.full(M, 1.0 / M) if pred_prob is None else np.asarray(pred_prob)
    cmap = plt.get_cmap("tab10")
    for k in np.argsort(-prob):
        colour = cmap(k % 10)
        ax.plot(pred_xy[k, :, 0], pred_xy[k, :, 1], color=colour, linewidth=1 + 3 * prob[k], zorder=8,
                label=f"mode {k}: p={prob[k]:.2f}")
        if pred_cov is not None:
            for t in range(ellipse_every - 1, pred_xy.shape[1], ellipse_every):
                ax.add_patch(_ellipse(pred_xy[k, t], pred_cov[k, t], colour, 0.8))


def _frame(ax, pts: list[np.ndarray], view_m: float | None) -> None:
    """A square view centred on the points (half-width `view_m`, or fitted to them), axes in metres."""
    allp = np.concatenate([p for p in pts if len(p)] + [np.zeros((1, 2))])
    centre = 0.5 * (allp.min(0) + allp.max(0))
    half = view_m if view_m is not None else max(25.0, 0.6 * float((allp.max(0) - allp.min(0)).max()) + 10.0)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.grid(alpha=0.2)
    ax.set_xlabel("x along target heading at t0 [m]")
    ax.set_ylabel("y [m]")
