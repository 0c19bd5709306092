"""Map polylines cut into fixed-length segments and indexed for radius queries.

Every polyline is resampled at a spacing of segment_length_m / (segment_points - 1) and cut into pieces of
segment_length_m; each piece is one segment of `segment_points` points (the last piece of a polyline is shorter: its
end point is kept exactly and the remaining points are masked). A KD-tree over segment centres answers "segments
within r of these targets" in O(log S) per target, so the index is built once per map and reused at 10 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


def cut_polyline(points: np.ndarray, segment_length_m: float, segment_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Resample one (n, 2) polyline into segments.

    Returns:
        xy (S, L, 2) world m and mask (S, L) bool; S = 0 for degenerate polylines (< 2 distinct points).
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) >= 2:
        keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0, axis=1)])
        pts = pts[keep]
    if len(pts) < 2:
        return np.zeros((0, segment_points, 2)), np.zeros((0, segment_points), bool)
    seg_len = np.hypot(*np.diff(pts, axis=0).T)  # (n-1,)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = cum[-1]
    spacing = segment_length_m / (segment_points - 1)
    n_seg = max(1, int(np.ceil(total / segment_length_m - 1e-9)))
    raw = np.arange(n_seg)[:, None] * segment_length_m + np.arange(segment_points)[None, :] * spacing  # (S, L)
    prev = np.concatenate([np.full((n_seg, 1), -1.0), raw[:, :-1]], axis=1)
    mask = (raw <= total + 1e-9) | (prev < total - 1e-9)  # points on the line, plus the clamped end point
    s = np.minimum(raw, total)
    xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=-1)
    good = mask.sum(axis=1) >= 2
    return xy[good], mask[good]


@dataclass
class SegmentIndex:
    """All segments of one map (world frame) with a KD-tree over their centres."""

    xy: np.ndarray  # (S, L, 2) m, world
    mask: np.ndarray  # (S, L) bool
    types: np.ndarray  # (S,) int64 MAP_TYPES ids
    centres: np.ndarray  # (S, 2) m
    reach_m: float  # max distance of any segment point from its centre
    tree: cKDTree | None

    @staticmethod
    def build(polylines: list[np.ndarray], types: list[int], segment_length_m: float, segment_points: int):
        xs, ms, ts = [], [], []
        for poly, t in zip(polylines, types, strict=True):
            xy, mask = cut_polyline(poly, segment_length_m, segment_points)
            xs.append(xy)
            ms.append(mask)
            ts.append(np.full(len(xy), t, dtype=np.int64))
        if not xs or sum(len(x) for x in xs) == 0:
            empty = np.zeros((0, segment_points, 2))
            return SegmentIndex(empty, np.zeros((0, segment_points), bool), np.zeros(0, np.int64), np.zeros((0, 2)),
                                0.0, None)
        xy, mask, typ = np.concatenate(xs), np.concatenate(ms), np.concatenate(ts)
        w = mask[..., None].astype(np.float64)
        centres = (xy * w).sum(1) / w.sum(1)
        reach = np.where(mask, np.linalg.norm(xy - centres[:, None], axis=-1), 0.0).max()
        return SegmentIndex(xy, mask, typ, centres, float(reach), cKDTree(centres))

    def __len__(self) -> int:
        return len(self.types)

    def query(self, origin_xy: np.ndarray, radius_m: float, max_segments: int) -> list[np.ndarray]:
        """Per target (B, 2), the ids of up to max_segments segments with a point within radius, nearest first."""
        out = []
        if self.tree is None:
            return [np.zeros(0, np.int64) for _ in range(len(origin_xy))]
        cands = self.tree.query_ball_point(origin_xy, radius_m + self.reach_m)
        for b, cand in enumerate(cands):
            cand = np.asarray(cand, dtype=np.int64)
            if len(cand) == 0:
                out.append(cand)
                continue
            d = np.linalg.norm(self.xy[cand] - origin_xy[b], axis=-1)  # (C, L)
            dmin = np.where(self.mask[cand], d, np.inf).min(axis=1)
            keep = dmin <= radius_m
            cand, dmin = cand[keep], dmin[keep]
            order = np.argsort(dmin, kind="stable")[:max_segments]
            out.append(cand[order])
        return out
