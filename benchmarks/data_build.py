"""Benchmark `cuae data build`: samples per second of a fresh cache build, and reading it back.

Full run: every recording under --root (the 133 shared INTERACTION recordings) at stride 10 with --workers
processes; the target is under 600 s on the 2-core box. Side by side in the same run: the same build code on a
subset with 1 worker (parallel speed-up ratio), a no-op incremental rebuild, and random `get_batch` reads from the
memory-mapped cache. `--quick` builds a 6-recording subset (about a minute).

    python -m benchmarks.data_build [--quick] [--root ../shared/data/interaction] [--workers 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import environment, timed, write_result
from model.data.batch import SampleConfig
from model.data.cache import build_cache, discover, open_split
from model.data.split import SplitConfig

REPO = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = REPO.parent / "shared" / "data" / "interaction"
TARGET_S = 600.0


def _subset_root(root: Path, dest: Path, per_scenario: int, scenarios: int) -> Path:
    """A symlinked data root holding the first `per_scenario` recordings of the first `scenarios` scenarios."""
    files = discover(root)
    by_scen: dict[str, list[str]] = {}
    for rel, scen in files.items():
        by_scen.setdefault(scen, []).append(rel)
    (dest / "maps").mkdir(parents=True, exist_ok=True)
    for scen in sorted(by_scen)[:scenarios]:
        for ext in (".osm", ".osm.gz"):
            if (root / "maps" / f"{scen}{ext}").exists():
                (dest / "maps" / f"{scen}{ext}").symlink_to(root / "maps" / f"{scen}{ext}")
        for rel in by_scen[scen][:per_scenario]:
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            (dest / rel).symlink_to(root / rel)
            ped = (root / rel).parent / (root / rel).name.replace("vehicle_", "pedestrian_")
            if ped.exists() and not (dest / rel).parent.joinpath(ped.name).exists():
                (dest / rel).parent.joinpath(ped.name).symlink_to(ped)
    return dest


def _build(root: Path, out: Path, cfg: SampleConfig, workers: int) -> tuple[dict, float]:
    split = SplitConfig()
    return timed(lambda: build_cache(root, out, cfg, split, workers=workers, progress=False))


def _read_rates(cache: Path, batch: int = 64, batches: int = 50) -> tuple[float, float]:
    """Random get_batch samples/s: first touch (includes page faults from disk), then the same batches again
    (resident pages: the gather cost alone)."""
    ds = open_split(cache, "train")
    rng = np.random.default_rng(0)
    index = [rng.integers(0, len(ds), batch) for _ in range(batches)]
    rates = []
    for _ in range(2):
        t = time.perf_counter()
        for idx in index:
            ds.get_batch(idx)
        rates.append(batch * batches / (time.perf_counter() - t))
    return rates[0], rates[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--stride", type=int, default=10)
    ap.add_argument("--tmp-dir", type=Path, default=None, help="where the throw-away caches go (default: system)")
    ap.add_argument("--keep", type=Path, default=None, help="move the full cache here instead of deleting it")
    args = ap.parse_args(argv)
    if not args.root.is_dir():
        raise SystemExit(f"--root {args.root}: not found (the benchmark needs INTERACTION-layout data)")
    cfg = SampleConfig(stride=args.stride)
    work = Path(tempfile.mkdtemp(prefix="cuae_bench_", dir=args.tmp_dir))
    try:
        root = _subset_root(args.root, work / "subset", 2, 3) if args.quick else args.root
        n_files = len(discover(root))
        manifest, seconds = _build(root, work / "cache", cfg, args.workers)
        total = manifest["counts"]["total"]
        _, noop_s = _build(root, work / "cache", cfg, args.workers)
        read_cold, read_hot = _read_rates(work / "cache")
        # side by side: the same code on a small subset with 1 worker vs --workers
        small = _subset_root(args.root, work / "small", 1 if args.quick else 2, 4)
        m1, s1 = _build(small, work / "small_w1", cfg, 1)
        mw, sw = _build(small, work / "small_wn", cfg, args.workers)
        result = {
            "mode": "quick" if args.quick else "full",
            "root": str(args.root), "files": n_files, "stride": args.stride, "workers": args.workers,
            "samples": total, "counts_by_split": manifest["counts"]["by_split"],
            "seconds": round(seconds, 2), "samples_per_s": round(total / seconds, 1),
            "target_s": TARGET_S, "within_target": bool(seconds < TARGET_S) if not args.quick else None,
            "cache_bytes": sum(f.stat().st_size for f in (work / "cache").rglob("*") if f.is_file()),
            "noop_rebuild_s": round(noop_s, 3),
            "get_batch64_samples_per_s": round(read_cold, 1),
            "get_batch64_resident_samples_per_s": round(read_hot, 1),
            "subset_files": len(discover(small)),
            "subset_samples_per_s_1_worker": round(m1["counts"]["total"] / s1, 1),
            "subset_samples_per_s_n_workers": round(mw["counts"]["total"] / sw, 1),
            "parallel_speedup": round(s1 / sw, 2),
            "load_average_at_end": os.getloadavg()[0],
            "cpu_count": os.cpu_count(),
            "environment": environment(),
        }
        if args.keep is not None and not args.quick:
            shutil.rmtree(args.keep, ignore_errors=True)
            shutil.move(str(work / "cache"), str(args.keep))
            result["kept_cache"] = str(args.keep)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    write_result("data_build", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
