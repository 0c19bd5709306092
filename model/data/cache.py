"""Sharded, memory-mappable sample cache: one shard per recording file, plus a JSON manifest.

Layout of `out_dir`:
    manifest.json                          format version, sample config, split config, per-shard entries
    shards/<scenario>/<file stem>/<field>.npy  one .npy per `batch.field_specs` field, leading axis = samples
    shards/<scenario>/<file stem>/track_id.npy, frame_id.npy, case_id.npy   per-sample identifiers
    shards/<scenario>/<file stem>/alt_*.npy   only where the recording has a known-truth sidecar
                                           (`<stem>_alternatives.npz`, model.data.simulate): per sample the true
                                           alternative futures (ALT_FIELDS), in the sample's agent frame
Each shard entry records the source files' sha256, the sample count, the skips (short tracks, gap frames) and the
split. Rebuilding is incremental: shards whose sources and sample config are unchanged are kept. Samples come from
`scene.build_samples` (the serving path) plus `features.future_features`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from model.checkpoint import file_sha256
from model.data.batch import (
    ARRAY_FIELDS,
    SampleConfig,
    TrajectoryBatch,
    check_restrictable,
    field_specs,
    restrict_arrays,
)
from model.data.features import future_features, rotation, to_agent_frame
from model.data.interaction import (
    TrackError,
    _sibling_pedestrians,
    active_tracks,
    futures,
    histories,
    read_recording,
    sample_times,
)
from model.data.lanelet2 import read_map
from model.data.scene import build_samples
from model.data.split import SplitConfig, assign_splits

CACHE_FORMAT = 1
META_FIELDS = ("track_id", "frame_id", "case_id")
# known-truth alternatives (R = routes per sample, padded): alt_xy (n, R, F, 2) float32 m in the agent frame,
# alt_prob (n, R) float32 (probability of the route given it is still open at t0), alt_valid / alt_observed (n, R)
# bool (a real route / the one the recorded future took), alt_route (n, R) str label
ALT_FIELDS = ("alt_xy", "alt_prob", "alt_valid", "alt_observed", "alt_route")
# with `simulate --redraws N`: alt_redrawn_xy (n, R, N, F, 2) float32, each route rolled out N times with the car's
# hidden behaviour drawn again (model.data.simulate.redraw_hidden); present only where every forked sample has it
ALT_REDRAWN = "alt_redrawn_xy"
# fields whose second axis is the neighbour or the map-segment axis (narrowed configs gather only its prefix)
_PREFIX_FIELDS = frozenset({"neigh_xy", "neigh_yaw", "neigh_vel", "neigh_size", "neigh_type", "neigh_mask",
                            "map_xy", "map_type", "map_mask"})
_TRACK_FILE = re.compile(r"(^vehicle_tracks_\d+\.csv(\.gz)?$)|(_(train|val)\.csv(\.gz)?$)")


def discover(data_root: Path) -> dict[str, str]:
    """Track files under data_root (relative path -> scenario/map name), sorted."""
    found = {}
    for p in sorted(data_root.rglob("*.csv*")):
        if p.is_file() and _TRACK_FILE.search(p.name) and "maps" not in p.relative_to(data_root).parts:
            rel = str(p.relative_to(data_root))
            found[rel] = p.parent.name if p.name.startswith("vehicle_tracks_") else re.sub(
                r"_(train|val)\.csv(\.gz)?$", "", p.name)
    return found


def source_hashes(data_root: Path, rel: str) -> dict[str, str]:
    """sha256 of a track file and of the sibling files it pulls in (pedestrians)."""
    path = data_root / rel
    out = {rel: file_sha256(path)}
    ped = _sibling_pedestrians(path)
    if ped is not None:
        out[str(ped.relative_to(data_root))] = file_sha256(ped)
    alt = alternatives_path(path)
    if alt.exists():
        out[str(alt.relative_to(data_root))] = file_sha256(alt)
    return out


def alternatives_path(track_file: Path) -> Path:
    """The known-truth sidecar of a recording: <stem>_alternatives.npz beside it."""
    return track_file.with_name(track_file.name.split(".csv")[0] + "_alternatives.npz")


def attach_alternatives(path: Path, meta: dict[str, np.ndarray], origin_xy: np.ndarray, origin_yaw: np.ndarray,
                        future_frames: int) -> dict[str, np.ndarray]:
    """ALT_FIELDS for the samples (meta track_id/frame_id) from a `_alternatives.npz`; unmatched samples get none."""
    try:
        with np.load(path, allow_pickle=False) as z:
            alt = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the alternatives file ({exc})") from None
    need = ("track_id", "frame_id", "route", "prob", "observed", "valid", "xy")
    missing = [k for k in need if k not in alt]
    if missing:
        raise ValueError(f"{path}: alternatives file lacks {missing}")
    if alt["xy"].shape[2] != future_frames:
        raise ValueError(f"{path}: alternatives have {alt['xy'].shape[2]} future frames, samples {future_frames}")
    n, R = len(meta["frame_id"]), alt["prob"].shape[1]
    out = {"alt_xy": np.zeros((n, R, future_frames, 2), np.float32), "alt_prob": np.zeros((n, R), np.float32),
           "alt_valid": np.zeros((n, R), bool), "alt_observed": np.zeros((n, R), bool),
           "alt_route": np.full((n, R), "", dtype="U8")}
    where = {(str(t), int(f)): i for i, (t, f) in enumerate(zip(alt["track_id"], alt["frame_id"], strict=True))}
    rows = np.asarray([where.get((str(t), int(f)), -1) for t, f in zip(meta["track_id"], meta["frame_id"],
                                                                          strict=True)], dtype=np.int64)
    hit = np.flatnonzero(rows >= 0)
    if "redrawn_xy" in alt:  # (m, R, N, F, 2) world frame
        out[ALT_REDRAWN] = np.zeros((n, R, *alt["redrawn_xy"].shape[2:]), np.float32)
    if hit.size:
        src = rows[hit]
        rot = rotation(origin_yaw[hit])
        out["alt_xy"][hit] = _alternatives_in_agent_frame(alt["xy"][src], origin_xy[hit], rot, alt["valid"][src])
        out["alt_prob"][hit] = alt["prob"][src]
        out["alt_valid"][hit], out["alt_observed"][hit] = alt["valid"][src], alt["observed"][src]
        out["alt_route"][hit] = alt["route"][src]
        if ALT_REDRAWN in out:
            out[ALT_REDRAWN][hit] = _alternatives_in_agent_frame(alt["redrawn_xy"][src], origin_xy[hit], rot,
                                                                 alt["valid"][src])
    return out


def _alternatives_in_agent_frame(world_xy: np.ndarray, origin_xy: np.ndarray, rot: np.ndarray,
                                 valid: np.ndarray) -> np.ndarray:
    """(m, R, ..., 2) world-frame futures -> each sample's agent frame, 0 on padded routes (valid (m, R) False)."""
    xy = to_agent_frame(world_xy.reshape(len(world_xy), -1, 2), origin_xy, rot).reshape(world_xy.shape)
    return np.where(valid.reshape(*valid.shape, *[1] * (world_xy.ndim - 2)), xy, 0.0)


def map_path(data_root: Path, scenario: str) -> Path | None:
    for cand in (data_root / "maps" / f"{scenario}.osm", data_root / "maps" / f"{scenario}.osm.gz"):
        if cand.exists():
            return cand
    return None


@lru_cache(maxsize=16)
def _cached_map(path: str):
    return read_map(path).polylines


def recording_samples(rec, polylines, cfg: SampleConfig, only_frame: int | None = None,
                      targets: np.ndarray | None = None) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """All samples of one recording (or of one t0 frame): (arrays per field, meta arrays), stacked over targets."""
    chunks: list[dict[str, np.ndarray]] = []
    fut_world: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    meta: dict[str, list] = {k: [] for k in META_FIELDS}
    for case, t0, tgt in sample_times(rec, cfg, only_frame, targets):
        agents = histories(rec, active_tracks(rec, t0, cfg, case), t0, cfg)
        chunks.append(build_samples(agents, [str(rec.track_ids[k]) for k in tgt], polylines, cfg))
        fut_world.append(futures(rec, tgt, t0, cfg))
        meta["track_id"].extend(rec.track_ids[tgt].tolist())
        meta["frame_id"].extend([t0] * len(tgt))
        meta["case_id"].extend([case] * len(tgt))
    specs = field_specs(cfg)
    if chunks:
        stacked = {k: np.concatenate([c[k] for c in chunks]) for k in ARRAY_FIELDS}
        # ground truth for all targets at once (row-wise maths: identical to per-scene calls, much faster)
        fxy, fyaw, fmask = (np.concatenate([f[i] for f in fut_world]) for i in range(3))
        stacked.update(future_features(fxy, fyaw, fmask, stacked["origin_xy"], stacked["origin_yaw"],
                                       stacked["speed"].astype(np.float64),
                                       stacked["size"][:, 0].astype(np.float64), cfg.dt_s))
    else:
        stacked = {k: np.zeros((0, *shape), dtype) for k, (shape, dtype) in specs.items()}
    meta_arr = {"track_id": np.asarray(meta["track_id"], dtype="U32"),
                "frame_id": np.asarray(meta["frame_id"], dtype=np.int64),
                "case_id": np.asarray(meta["case_id"], dtype=np.int64)}
    return stacked, meta_arr


def _build_shard(job: tuple[str, str, str, str, dict]) -> dict:
    """Worker: read one recording, write its shard, return its manifest entry."""
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    data_root, rel, scenario, shard_dir, cfg_dict = job
    cfg = SampleConfig(**cfg_dict)
    t = time.perf_counter()
    rec = read_recording(Path(data_root) / rel)
    mp = map_path(Path(data_root), scenario)
    polylines = _cached_map(str(mp)) if mp is not None else None
    arrays, meta = recording_samples(rec, polylines, cfg)
    alt_file = alternatives_path(Path(data_root) / rel)
    alts = attach_alternatives(alt_file, meta, arrays["origin_xy"], arrays["origin_yaw"], cfg.future_frames) \
        if alt_file.exists() else {}
    tmp = Path(shard_dir + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, arr in {**arrays, **meta, **alts}.items():
        np.save(tmp / f"{name}.npy", np.ascontiguousarray(arr))
    shutil.rmtree(shard_dir, ignore_errors=True)
    os.replace(tmp, shard_dir)
    vehicle = rec.is_vehicle
    span = rec.last_frame - rec.first_frame + 1
    return {
        "file": rel, "scenario": scenario, "count": int(len(meta["frame_id"])),
        "map": str(mp.name) if mp is not None else None,
        "tracks": int(rec.num_tracks), "vehicle_tracks": int(vehicle.sum()),
        "skipped_short_tracks": int((vehicle & (span < cfg.history_frames + cfg.future_frames)).sum()),
        "gap_frames": int(rec.gap_frames), "rows": int(rec.rows), "seconds": round(time.perf_counter() - t, 3),
        "alternatives": int(alts["alt_valid"].any(-1).sum()) if alts else 0,
    }


def _shard_dir(out_dir: Path, rel: str, scenario: str) -> Path:
    stem = Path(rel).name.split(".csv")[0]
    return out_dir / "shards" / scenario / stem


def build_cache(data_root, out_dir, cfg: SampleConfig, split: SplitConfig, workers: int = 1,
                progress: bool = True) -> dict:
    """Build (or update) the cache of every track file under data_root; returns the manifest written."""
    data_root, out_dir = Path(data_root), Path(out_dir)
    files = discover(data_root)
    if not files:
        raise ValueError(f"{data_root}: no INTERACTION track files found (vehicle_tracks_NNN.csv[.gz] or *_train.csv)")
    missing_maps = sorted({s for s in files.values() if map_path(data_root, s) is None})
    if missing_maps:
        raise ValueError(f"{data_root}/maps: no map for scenario(s) {missing_maps} (expected maps/<scenario>.osm)")
    out_dir.mkdir(parents=True, exist_ok=True)
    old = _read_manifest(out_dir) if (out_dir / "manifest.json").exists() else None
    same_cfg = old is not None and old.get("sample_config") == asdict(cfg) and old.get("format") == CACHE_FORMAT
    old_shards = {s["file"]: s for s in old["shards"]} if same_cfg else {}
    t_start = time.perf_counter()
    hashes = {rel: source_hashes(data_root, rel) for rel in files}
    entries, jobs = {}, []
    for rel, scen in files.items():
        prev = old_shards.get(rel)
        if prev is not None and prev.get("sources") == hashes[rel] and _shard_dir(out_dir, rel, scen).is_dir():
            entries[rel] = prev
        else:
            jobs.append((str(data_root), rel, scen, str(_shard_dir(out_dir, rel, scen)), asdict(cfg)))
    jobs.sort(key=lambda j: -(data_root / j[1]).stat().st_size)  # biggest first balances the workers
    results = _run_jobs(jobs, workers, progress)
    for res in results:
        res["sources"] = hashes[res["file"]]
        entries[res["file"]] = res
    if old is not None:  # drop shards of files that disappeared
        for s in old["shards"]:
            if s["file"] not in files:
                shutil.rmtree(_shard_dir(out_dir, s["file"], s["scenario"]), ignore_errors=True)
    assignment = assign_splits(files, split)
    shards = []
    for rel in files:
        e = dict(entries[rel])
        e["split"] = assignment[rel]
        shards.append(e)
    used = {src for rel in files for src in hashes[rel]}
    unused = sorted(str(p.relative_to(data_root)) for p in data_root.rglob("*.csv*")
                    if p.is_file() and str(p.relative_to(data_root)) not in used)
    manifest = {
        "format": CACHE_FORMAT,
        "created_unix": time.time(),
        "data_root": str(data_root),
        "sample_config": asdict(cfg),
        "split_config": {**asdict(split), "val_files": list(split.val_files)},
        "fields": {k: [list(shape), np.dtype(dt).name] for k, (shape, dt) in field_specs(cfg).items()},
        "shards": shards,
        "unused_files": unused,  # e.g. pedestrian tracks without a vehicle recording of the same session
        "counts": _counts(shards),
        "build": {"rebuilt_files": len(jobs), "reused_files": len(files) - len(jobs), "workers": workers,
                  "seconds": round(time.perf_counter() - t_start, 2)},
    }
    tmp = out_dir / "manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, out_dir / "manifest.json")
    return manifest


def _run_jobs(jobs: list, workers: int, progress: bool) -> list[dict]:
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc="recordings", unit="file", disable=not progress or not jobs)
    results = []
    try:
        if workers <= 1 or len(jobs) <= 1:
            for job in jobs:
                results.append(_safe(job))
                bar.update(1)
        else:
            with get_context("fork").Pool(workers) as pool:
                for res in pool.imap_unordered(_safe, jobs):
                    results.append(res)
                    bar.update(1)
    finally:
        bar.close()
    errors = [r["error"] for r in results if "error" in r]
    if errors:
        raise TrackError("; ".join(errors))
    return results


def _safe(job) -> dict:
    try:
        return _build_shard(job)
    except ValueError as exc:  # TrackError / MapError carry file and line
        return {"error": str(exc)}


def _counts(shards: list[dict]) -> dict:
    out: dict = {"total": 0, "by_split": {}, "by_scenario": {}, "files_by_split": {}}
    for s in shards:
        out["total"] += s["count"]
        out["by_split"][s["split"]] = out["by_split"].get(s["split"], 0) + s["count"]
        out["files_by_split"][s["split"]] = out["files_by_split"].get(s["split"], 0) + 1
        per = out["by_scenario"].setdefault(s["scenario"], {})
        per[s["split"]] = per.get(s["split"], 0) + s["count"]
    return out


def _read_manifest(cache_dir: Path) -> dict:
    path = Path(cache_dir) / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read cache manifest ({exc})") from None
    if manifest.get("format") != CACHE_FORMAT:
        raise ValueError(f"{path}: cache format {manifest.get('format')} != {CACHE_FORMAT}; rebuild the cache")
    return manifest


@dataclass
class _Shard:
    entry: dict
    arrays: dict[str, np.ndarray]  # memory-mapped


class TrajectoryDataset:
    """The samples of one split, memory-mapped shard by shard; `get_batch` gathers rows into a TrajectoryBatch."""

    def __init__(self, cache_dir: Path, split: str, sample: SampleConfig | None = None):
        self.cache_dir = Path(cache_dir)
        self.manifest = _read_manifest(self.cache_dir)
        self.cfg = SampleConfig(**self.manifest["sample_config"])  # how the stored samples were cut
        # what get_batch returns: the stored layout narrowed to this config (None: as stored)
        self.sample: SampleConfig | None = None
        if sample is not None:
            self.narrow(sample)
        specs = field_specs(self.cfg)
        for name, (shape, dt) in self.manifest["fields"].items():
            if name not in specs or tuple(specs[name][0]) != tuple(shape) or np.dtype(specs[name][1]).name != dt:
                raise ValueError(f"{self.cache_dir}: field {name!r} {shape}/{dt} does not match batch.field_specs;"
                                 " rebuild the cache")
        splits = {s["split"] for s in self.manifest["shards"]}
        if split not in splits:
            raise ValueError(f"{self.cache_dir}: no split {split!r} (have {sorted(splits)})")
        self.shards: list[_Shard] = []
        for e in self.manifest["shards"]:
            if e["split"] != split or e["count"] == 0:
                continue
            d = _shard_dir(self.cache_dir, e["file"], e["scenario"])
            # plain ndarray views of the maps: np.memmap's Python-level __getitem__ costs ~25 us per gather
            arrays = {n: np.asarray(np.load(d / f"{n}.npy", mmap_mode="r")) for n in (*ARRAY_FIELDS, *META_FIELDS)}
            if len(arrays["speed"]) != e["count"]:
                raise ValueError(f"{d}: {len(arrays['speed'])} samples on disk, manifest says {e['count']}")
            self.shards.append(_Shard(e, arrays))
        counts = np.asarray([s.entry["count"] for s in self.shards], dtype=np.int64)
        self.starts = np.concatenate([[0], np.cumsum(counts)])
        self.shard_of = np.repeat(np.arange(len(self.shards)), counts)  # (n,)
        self.scenarios = np.repeat(np.asarray([s.entry["scenario"] for s in self.shards], dtype=object), counts)
        self.files = np.repeat(np.asarray([s.entry["file"] for s in self.shards], dtype=object), counts)

    def narrow(self, sample: SampleConfig) -> None:
        """Narrow every later batch to `sample` (its nearest neighbours / segments within its radii); ValueError
        naming the field when the stored samples cannot be narrowed to it."""
        check_restrictable(self.cfg, sample)
        self.sample = sample

    def __len__(self) -> int:
        return int(self.starts[-1])

    def column(self, name: str) -> np.ndarray:
        """One field over the whole split (concatenated, loaded)."""
        return np.concatenate([s.arrays[name] for s in self.shards]) if self.shards else np.zeros(0)

    def get_arrays(self, indices: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, list]]:
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"indices out of range [0, {len(self)})")
        shard = self.shard_of[idx]
        local = idx - self.starts[shard]
        view = self.sample or self.cfg
        # narrowed configs gather only the kept prefix of the neighbour / segment axes
        view_counts = replace(self.cfg, max_neighbours=view.max_neighbours, max_segments=view.max_segments)
        specs = field_specs(view_counts)
        out = {n: np.empty((len(idx), *shape), dtype=dt) for n, (shape, dt) in specs.items()}
        meta_arr = {"track_id": np.empty(len(idx), dtype="U32"), "frame_id": np.empty(len(idx), np.int64),
                    "case_id": np.empty(len(idx), np.int64)}
        for s in np.unique(shard):
            sel = np.flatnonzero(shard == s)
            rows = local[sel]
            for n in ARRAY_FIELDS:
                stored = self.shards[s].arrays[n]
                out[n][sel] = stored[:, : out[n].shape[1]][rows] if n in _PREFIX_FIELDS else stored[rows]
            for n in META_FIELDS:
                meta_arr[n][sel] = self.shards[s].arrays[n][rows]
        meta = {"scenario": self.scenarios[idx].tolist(), "file": self.files[idx].tolist(),
                **{k: v.tolist() for k, v in meta_arr.items()}}
        if self.sample is not None:
            out = restrict_arrays(out, self.cfg, self.sample)
        return out, meta

    def get_batch(self, indices: np.ndarray) -> TrajectoryBatch:
        arrays, meta = self.get_arrays(indices)
        return TrajectoryBatch.from_numpy(arrays, meta)

    def alternatives_indices(self) -> np.ndarray:
        """Indices of the samples that carry known-truth alternatives (sorted)."""
        out = []
        for s, shard in enumerate(self.shards):
            if shard.entry.get("alternatives", 0):
                valid = np.load(self._dir(shard) / "alt_valid.npy", mmap_mode="r")
                out.append(self.starts[s] + np.flatnonzero(np.asarray(valid).any(-1)))
        return np.concatenate(out).astype(np.int64) if out else np.zeros(0, np.int64)

    def get_alternatives(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """ALT_FIELDS (and ALT_REDRAWN where every shard with alternatives has it) for the samples (all-invalid rows
        where a sample has none); raises without any in the cache."""
        idx = np.asarray(indices, dtype=np.int64)
        with_alt = [s for s in self.shards if s.entry.get("alternatives", 0)]
        if not with_alt:
            raise ValueError(f"{self.cache_dir}: no known-truth alternatives in this split (simulate --known-truth)")
        fields = ALT_FIELDS
        if all((self._dir(s) / f"{ALT_REDRAWN}.npy").is_file() for s in with_alt):
            fields = (*ALT_FIELDS, ALT_REDRAWN)
        first = {n: np.load(self._dir(with_alt[0]) / f"{n}.npy", mmap_mode="r") for n in fields}
        out = {n: np.zeros((len(idx), *a.shape[1:]), a.dtype) for n, a in first.items()}
        shard = self.shard_of[idx]
        local = idx - self.starts[shard]
        for s in np.unique(shard):
            if not self.shards[s].entry.get("alternatives", 0):
                continue
            sel = np.flatnonzero(shard == s)
            for n in fields:
                out[n][sel] = np.load(self._dir(self.shards[s]) / f"{n}.npy", mmap_mode="r")[local[sel]]
        return out

    def _dir(self, shard: _Shard) -> Path:
        return _shard_dir(self.cache_dir, shard.entry["file"], shard.entry["scenario"])


def open_split(cache_dir, split: str, sample: SampleConfig | None = None) -> TrajectoryDataset:
    """Open one split ("train" or "val") of a built cache; `sample` narrows batches to a model's sample config."""
    return TrajectoryDataset(Path(cache_dir), split, sample)
