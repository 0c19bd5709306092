"""`cuae data build|stats|simulate`: build the sample cache, summarise it, simulate a licence-free data root."""

from __future__ import annotations

import argparse
import sys
import time

from cuae_cli.common import UsageError, emit_json


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    b = sub.add_parser("build", help="turn a data root (maps/, train/) into a sharded sample cache")
    b.add_argument("--root", required=True, help="data root holding maps/<Name>.osm and train/<Name>/*.csv[.gz]")
    b.add_argument("--out", required=True, help="cache directory (created; updated incrementally)")
    b.add_argument("--stride", type=int, default=1, help="frames between consecutive t0 (1 = every frame)")
    b.add_argument("--history-frames", type=int, default=10)
    b.add_argument("--future-frames", type=int, default=30)
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--val-fraction", type=float, default=0.1)
    b.add_argument("--min-val-files", type=int, default=10)
    b.add_argument("--val-files", nargs="*", default=[], help="relative paths held out as val (replaces the rule)")
    b.add_argument("--seed", type=int, default=0, help="seed of the file-level split")
    b.add_argument("--no-progress", action="store_true")
    s = sub.add_parser("stats", help="counts per scenario and split, speed distribution, slow/parked share")
    s.add_argument("--cache", required=True, help="cache directory written by `cuae data build`")
    m = sub.add_parser("simulate", help="simulate intersection/roundabout/merge traffic with highway-env")
    m.add_argument("--out", required=True, help="output data root (maps/, train/)")
    m.add_argument("--minutes", type=float, default=3.0, help="simulated minutes per scenario")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--scenarios", nargs="*", default=["intersection", "roundabout", "merge"])
    m.add_argument("--recording-s", type=float, default=60.0, help="seconds of traffic per recording file")
    m.add_argument("--known-truth", action="store_true",
                   help="also fork the last --test-files recordings per scenario at every t0 (frame_id %% "
                        "--stride == 0) into the true alternative futures, one per possible route")
    m.add_argument("--test-files", type=int, default=1, help="recordings per scenario that get alternatives")
    m.add_argument("--stride", type=int, default=10, help="t0 grid of the alternatives (use it in `data build`)")
    m.add_argument("--redraws", type=int, default=0,
                   help="with --known-truth: also roll every route out this many times with the car's hidden "
                        "behaviour (IDM target speed and exponent) drawn again (redrawn_xy in the sidecar)")


def run(args: argparse.Namespace) -> int:
    return {"build": _build, "stats": _stats, "simulate": _simulate}[args.data_command](args)


def _build(args) -> int:
    from pathlib import Path

    from model.data.batch import SampleConfig
    from model.data.cache import build_cache
    from model.data.split import SplitConfig

    if args.stride < 1:
        raise UsageError(f"--stride must be >= 1, got {args.stride}")
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if not Path(args.root).is_dir():
        raise UsageError(f"--root {args.root}: not a directory")
    cfg = SampleConfig(history_frames=args.history_frames, future_frames=args.future_frames, stride=args.stride)
    split = SplitConfig(val_fraction=args.val_fraction, min_val_files=args.min_val_files, seed=args.seed,
                        val_files=tuple(args.val_files))
    t = time.perf_counter()
    try:
        manifest = build_cache(args.root, args.out, cfg, split, workers=args.workers, progress=not args.no_progress)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    seconds = time.perf_counter() - t
    counts = manifest["counts"]
    if manifest["unused_files"]:
        print(f"note: {len(manifest['unused_files'])} CSV file(s) not used (no vehicle recording to attach them to):"
              f" {manifest['unused_files']}", file=sys.stderr)
    print(f"{counts['total']} samples ({counts['by_split']}) from {len(manifest['shards'])} files "
          f"in {seconds:.1f} s -> {args.out}", file=sys.stderr)
    emit_json({"cache": str(args.out), "counts": counts, "build": manifest["build"], "seconds": round(seconds, 2),
               "unused_files": manifest["unused_files"],
               "samples_per_s": round(counts["total"] / max(seconds, 1e-9), 1)})
    return 0


def _stats(args) -> int:
    from model.data.stats import cache_stats, format_table

    try:
        stats = cache_stats(args.cache)
    except (ValueError, OSError) as exc:
        raise UsageError(f"--cache {args.cache}: {exc}") from None
    print(format_table(stats), file=sys.stderr)
    emit_json(stats)
    return 0


def _simulate(args) -> int:
    from model.data.simulate import SCENARIOS, simulate

    bad = [s for s in args.scenarios if s not in SCENARIOS]
    if bad:
        raise UsageError(f"--scenarios: unknown {bad} (choose from {list(SCENARIOS)})")
    if not args.minutes > 0:
        raise UsageError(f"--minutes must be > 0, got {args.minutes}")
    if not args.recording_s > 0:
        raise UsageError(f"--recording-s must be > 0, got {args.recording_s}")
    if args.test_files < 1 or args.stride < 1:
        raise UsageError(f"--test-files and --stride must be >= 1, got {args.test_files}, {args.stride}")
    if args.redraws < 0 or (args.redraws and not args.known_truth):
        raise UsageError(f"--redraws must be >= 0 and needs --known-truth, got {args.redraws}")
    t = time.perf_counter()
    summary = simulate(args.out, minutes=args.minutes, seed=args.seed, scenarios=tuple(args.scenarios),
                       recording_s=args.recording_s, known_truth=args.known_truth, test_files=args.test_files,
                       stride=args.stride, redraws=args.redraws)
    emit_json({**summary, "seconds": round(time.perf_counter() - t, 2)})
    return 0
