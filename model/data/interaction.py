"""INTERACTION track readers: v1 recordings and v1.2 case files, plain CSV or gzip, vehicles and pedestrians.

Layouts (see /work/shared/docs/data.md):
- v1: `<scenario>/vehicle_tracks_NNN.csv[.gz]` (+ `pedestrian_tracks_NNN.csv[.gz]` of the same session, merged in as
  neighbours), frame ids global to the recording.
- v1.2: `<location>_train.csv` / `_val.csv` with a leading `case_id`; each case is its own scene (frames restart).

A `Recording` keeps every track densely over its frame range (a row per frame, `present` False in gaps), so a window
of any track is one slice. Bad input raises `TrackError` naming the file and line; gaps inside a track are allowed
(masked, counted in `Recording.gap_frames`) and never produce targets.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from model.data.batch import SampleConfig
from model.data.features import AGENT_TYPE_INDEX, VEHICLE_TYPES
from model.data.scene import AgentHistory

BASE_COLUMNS = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy")
VEHICLE_COLUMNS = BASE_COLUMNS + ("psi_rad", "length", "width")
PEDESTRIAN_SIZE_M = 1.0  # pedestrians/bicycles carry no size: 1 x 1 m as in the authors' pipeline
_V1_NAME = re.compile(r"^(vehicle|pedestrian)_tracks_(\d+)\.csv(\.gz)?$")


class TrackError(ValueError):
    """Malformed track file (the message names the file and line)."""


@dataclass
class Recording:
    """All tracks of one file. Track k occupies dense rows offset[k] : offset[k+1] (frames first[k]..last[k])."""

    path: Path
    scenario: str  # map name (== scenario folder / location), e.g. DR_USA_Roundabout_FT
    layout: str  # "v1" or "v1.2"
    track_ids: np.ndarray  # (T,) str
    agent_types: np.ndarray  # (T,) str (INTERACTION names)
    case_ids: np.ndarray  # (T,) int64, 0 in v1
    length_m: np.ndarray  # (T,)
    width_m: np.ndarray  # (T,)
    first_frame: np.ndarray  # (T,) int64
    last_frame: np.ndarray  # (T,) int64
    offset: np.ndarray  # (T+1,) int64
    xy: np.ndarray  # (R, 2) m world
    vel: np.ndarray  # (R, 2) m/s world
    yaw: np.ndarray  # (R,) rad world (psi_rad for vehicles)
    present: np.ndarray  # (R,) bool
    gap_frames: int  # frames missing inside tracks (masked)
    rows: int  # CSV rows read

    @property
    def num_tracks(self) -> int:
        return len(self.track_ids)

    @property
    def is_vehicle(self) -> np.ndarray:
        return np.isin(self.agent_types, list(VEHICLE_TYPES))

    @property
    def cases(self) -> np.ndarray:
        return np.unique(self.case_ids)

    def tracks_of_case(self, case_id: int) -> np.ndarray:
        """Track indices of one case (all tracks in v1), from an index built once (v1.2 files hold many cases)."""
        if not hasattr(self, "_case_index"):
            order = np.argsort(self.case_ids, kind="stable")
            keys, starts = np.unique(self.case_ids[order], return_index=True)
            bounds = np.append(starts, len(order))
            self._case_index = {int(k): order[bounds[i] : bounds[i + 1]] for i, k in enumerate(keys)}
        return self._case_index.get(int(case_id), np.zeros(0, dtype=np.int64))


def _line_of(df: pd.DataFrame, i: int) -> int:
    return int(df["_line"].iloc[i])


def _read_table(path: Path) -> pd.DataFrame:
    """Read and validate one CSV (any layout) into a DataFrame with a `_line` column (1-based file line)."""
    try:
        df = pd.read_csv(path, dtype={"track_id": str, "agent_type": str, "case_id": str}, compression="infer",
                         skipinitialspace=True, keep_default_na=True)
    except pd.errors.EmptyDataError:
        raise TrackError(f"{path}:1: empty file (no header)") from None
    except pd.errors.ParserError as exc:
        raise TrackError(f"{path}: malformed CSV: {exc}") from None
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise TrackError(f"{path}: cannot read ({exc})") from None
    missing = [c for c in BASE_COLUMNS if c not in df.columns]
    if missing:
        raise TrackError(f"{path}:1: missing columns {missing} (header: {list(df.columns)})")
    df["_line"] = np.arange(len(df), dtype=np.int64) + 2
    numeric = ["frame_id", "timestamp_ms", "x", "y", "vx", "vy"] + [c for c in ("psi_rad", "length", "width")
                                                                     if c in df.columns]
    for col in numeric + (["case_id"] if "case_id" in df.columns else []):
        raw = df[col]
        if raw.dtype == object or str(raw.dtype).startswith(("str", "string")):
            conv = pd.to_numeric(raw, errors="coerce")
            bad = conv.isna() & raw.notna()
            if bad.any():
                i = int(np.argmax(bad.to_numpy()))
                raise TrackError(f"{path}:{_line_of(df, i)}: column {col!r} value {raw.iloc[i]!r} is not a number")
            df[col] = conv
    for col in ("track_id", "agent_type", "frame_id", "x", "y", "vx", "vy") + (("case_id",) if "case_id" in df else ()):
        vals = df[col]
        bad = vals.isna().to_numpy().copy()
        if vals.dtype.kind == "f":
            bad |= ~np.isfinite(vals.to_numpy())
        if bad.any():
            i = int(np.argmax(bad))
            raise TrackError(f"{path}:{_line_of(df, i)}: column {col!r} is empty, NaN or infinite")
    unknown = ~df["agent_type"].isin(list(AGENT_TYPE_INDEX)).to_numpy()
    if unknown.any():
        i = int(np.argmax(unknown))
        raise TrackError(f"{path}:{_line_of(df, i)}: unknown agent_type {df['agent_type'].iloc[i]!r}")
    frames = df["frame_id"].to_numpy(dtype=np.float64)
    if (frames != np.round(frames)).any():
        i = int(np.argmax(frames != np.round(frames)))
        raise TrackError(f"{path}:{_line_of(df, i)}: frame_id {frames[i]} is not an integer")
    vehicle = df["agent_type"].isin(list(VEHICLE_TYPES)).to_numpy()
    if vehicle.any():
        absent = [c for c in ("psi_rad", "length", "width") if c not in df.columns]
        if absent:
            raise TrackError(f"{path}:1: vehicle rows need columns {absent}")
        for col in ("psi_rad", "length", "width"):
            v = df[col].to_numpy(dtype=np.float64)
            bad = vehicle & ~np.isfinite(v)
            if col != "psi_rad":
                bad |= vehicle & np.isfinite(v) & (v <= 0)
            if bad.any():
                i = int(np.argmax(bad))
                raise TrackError(f"{path}:{_line_of(df, i)}: vehicle column {col!r} is empty, NaN, infinite or <= 0")
    return df


def _scenario_of(path: Path, layout: str) -> str:
    name = path.name.split(".csv")[0]
    if layout == "v1.2":
        return re.sub(r"_(train|val|test)$", "", name)
    return path.parent.name


def _sibling_pedestrians(path: Path) -> Path | None:
    m = _V1_NAME.match(path.name)
    if not m or m.group(1) != "vehicle":
        return None
    for ext in (".csv", ".csv.gz"):
        cand = path.parent / f"pedestrian_tracks_{m.group(2)}{ext}"
        if cand.exists():
            return cand
    return None


def read_recording(path: str | Path, include_pedestrians: bool = True) -> Recording:
    """Read one track file (v1 or v1.2, .csv or .csv.gz); v1 vehicle files pull in their pedestrian sibling."""
    path = Path(path)
    if not path.is_file():
        raise TrackError(f"{path}: no such file")
    tables = [(path, _read_table(path))]
    ped = _sibling_pedestrians(path) if include_pedestrians else None
    if ped is not None:
        tables.append((ped, _read_table(ped)))
    layout = "v1.2" if "case_id" in tables[0][1].columns else "v1"
    parts = []
    for src, df in tables:
        part = pd.DataFrame({
            "case": df["case_id"].to_numpy(np.int64) if "case_id" in df else np.zeros(len(df), np.int64),
            "track": df["track_id"].astype(str).to_numpy(),
            "frame": df["frame_id"].to_numpy(np.int64),
            "type": df["agent_type"].to_numpy(),
            "x": df["x"].to_numpy(np.float64), "y": df["y"].to_numpy(np.float64),
            "vx": df["vx"].to_numpy(np.float64), "vy": df["vy"].to_numpy(np.float64),
            "psi": df["psi_rad"].to_numpy(np.float64) if "psi_rad" in df else np.full(len(df), np.nan),
            "length": df["length"].to_numpy(np.float64) if "length" in df else np.full(len(df), np.nan),
            "width": df["width"].to_numpy(np.float64) if "width" in df else np.full(len(df), np.nan),
            "line": df["_line"].to_numpy(), "src": str(src),
        })
        parts.append(part)
    df = pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]
    return _to_recording(path, layout, df)


def _to_recording(path: Path, layout: str, df: pd.DataFrame) -> Recording:
    key = df["case"].astype(str) + "\x00" + df["track"]
    codes, uniques = pd.factorize(key, sort=False)
    frame = df["frame"].to_numpy()
    order = np.lexsort((frame, codes))
    codes, frame = codes[order], frame[order]
    dup = (np.diff(codes) == 0) & (np.diff(frame) == 0)
    if dup.any():
        i = order[int(np.argmax(dup)) + 1]
        raise TrackError(f"{df['src'].iloc[i]}:{df['line'].iloc[i]}: duplicate row for track "
                         f"{df['track'].iloc[i]!r} frame {frame[np.argmax(dup) + 1]}")
    T = len(uniques)
    starts = np.searchsorted(codes, np.arange(T))
    first = frame[starts]
    last = frame[np.append(starts[1:], len(codes)) - 1]
    span = last - first + 1
    offset = np.concatenate([[0], np.cumsum(span)]).astype(np.int64)
    dense = offset[codes] + frame - first[codes]
    R = int(offset[-1])
    xy, vel = np.zeros((R, 2)), np.zeros((R, 2))
    yaw, present = np.zeros(R), np.zeros(R, bool)
    xy[dense, 0], xy[dense, 1] = df["x"].to_numpy()[order], df["y"].to_numpy()[order]
    vel[dense, 0], vel[dense, 1] = df["vx"].to_numpy()[order], df["vy"].to_numpy()[order]
    psi = df["psi"].to_numpy()[order]
    heading = np.arctan2(vel[dense, 1], vel[dense, 0])
    yaw[dense] = np.where(np.isfinite(psi), psi, np.where(np.hypot(*vel[dense].T) > 0.1, heading, 0.0))
    present[dense] = True
    rows0 = order[starts]
    types = df["type"].to_numpy()[rows0].astype(str)
    vehicle = np.isin(types, list(VEHICLE_TYPES))
    length = np.where(vehicle, df["length"].to_numpy()[rows0], PEDESTRIAN_SIZE_M)
    width = np.where(vehicle, df["width"].to_numpy()[rows0], PEDESTRIAN_SIZE_M)
    length = np.where(np.isfinite(length) & (length > 0), length, PEDESTRIAN_SIZE_M)
    width = np.where(np.isfinite(width) & (width > 0), width, PEDESTRIAN_SIZE_M)
    return Recording(
        path=path, scenario=_scenario_of(path, layout), layout=layout,
        track_ids=df["track"].to_numpy()[rows0].astype(str), agent_types=types,
        case_ids=df["case"].to_numpy()[rows0].astype(np.int64), length_m=length.astype(np.float64),
        width_m=width.astype(np.float64), first_frame=first.astype(np.int64), last_frame=last.astype(np.int64),
        offset=offset, xy=xy, vel=vel, yaw=yaw, present=present, gap_frames=int(R - len(df)), rows=len(df),
    )


def window_rows(rec: Recording, tracks: np.ndarray, start_frame: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense row ids (A, n) of frames start_frame .. start_frame+n-1 of each track, and a validity mask (A, n)."""
    f = start_frame + np.arange(n)[None]  # (1, n)
    inside = (f >= rec.first_frame[tracks, None]) & (f <= rec.last_frame[tracks, None])
    rows = rec.offset[tracks, None] + np.clip(f - rec.first_frame[tracks, None], 0, None)
    rows = np.where(inside, rows, 0)
    return rows, inside & rec.present[rows]


def histories(rec: Recording, tracks: np.ndarray, t0: int, cfg: SampleConfig) -> list[AgentHistory]:
    """AgentHistory of each track over frames t0-H+1 .. t0."""
    H = cfg.history_frames
    rows, mask = window_rows(rec, tracks, t0 - H + 1, H)
    xy, yaw, vel = rec.xy[rows], rec.yaw[rows], rec.vel[rows]
    return [
        AgentHistory(track_id=str(rec.track_ids[k]), agent_type=str(rec.agent_types[k]), xy_m=xy[i], yaw_rad=yaw[i],
                     vel_mps=vel[i], mask=mask[i], length_m=float(rec.length_m[k]), width_m=float(rec.width_m[k]))
        for i, k in enumerate(tracks)
    ]


def active_tracks(rec: Recording, t0: int, cfg: SampleConfig, case_id: int = 0) -> np.ndarray:
    """Tracks of `case_id` observed in at least one frame of the history window ending at t0."""
    cand = rec.tracks_of_case(case_id)
    cand = cand[(rec.first_frame[cand] <= t0) & (rec.last_frame[cand] >= t0 - cfg.history_frames + 1)]
    if len(cand) == 0:
        return cand
    _, mask = window_rows(rec, cand, t0 - cfg.history_frames + 1, cfg.history_frames)
    return cand[mask.any(axis=1)]


def scene_at(recording: Recording, frame_id: int, cfg: SampleConfig, case_id: int | None = None) -> list[AgentHistory]:
    """Every agent observed in the history window ending at `frame_id` (v1.2 files need `case_id`)."""
    if case_id is None:
        cases = recording.cases
        if len(cases) > 1:
            raise ValueError(f"{recording.path}: holds {len(cases)} cases; pass case_id")
        case_id = int(cases[0]) if len(cases) else 0
    return histories(recording, active_tracks(recording, int(frame_id), cfg, case_id), int(frame_id), cfg)


def futures(rec: Recording, tracks: np.ndarray, t0: int, cfg: SampleConfig):
    """World-frame futures t0+1 .. t0+F: xy (B, F, 2), yaw (B, F), mask (B, F)."""
    rows, mask = window_rows(rec, tracks, t0 + 1, cfg.future_frames)
    return rec.xy[rows], rec.yaw[rows], mask


def sample_times(rec: Recording, cfg: SampleConfig, only_frame: int | None = None,
                 targets: np.ndarray | None = None) -> Iterator[tuple[int, int, np.ndarray]]:
    """(case_id, t0, target tracks) for t0 on the grid t0 % stride == 0 (or just `only_frame`) where some vehicle
    (or, given `targets` (T,) bool, some selected track) is observed in every frame t0-H+1 .. t0+F."""
    H, F = cfg.history_frames, cfg.future_frames
    cum = np.concatenate([[0], np.cumsum(rec.present)])
    vehicles = rec.is_vehicle if targets is None else np.asarray(targets, dtype=bool)
    for case in rec.cases:
        in_case = rec.tracks_of_case(case)
        in_case = in_case[vehicles[in_case] & (rec.last_frame[in_case] - rec.first_frame[in_case] + 1 >= H + F)]
        if len(in_case) == 0:
            continue
        lo = int(rec.first_frame[in_case].min()) + H - 1
        hi = int(rec.last_frame[in_case].max()) - F
        grid = range(lo + (-lo) % cfg.stride, hi + 1, cfg.stride) if only_frame is None else [only_frame]
        for t0 in grid:
            ok = in_case[(rec.first_frame[in_case] <= t0 - H + 1) & (rec.last_frame[in_case] >= t0 + F)]
            if len(ok) == 0:
                continue
            s = rec.offset[ok] + (t0 - H + 1 - rec.first_frame[ok])
            full = (cum[s + H + F] - cum[s]) == H + F
            if full.any():
                yield int(case), t0, ok[full]
