"""`cuae viz`: render trajectory samples (from a cache or straight from a recording) and predictions to PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cuae_cli.common import UsageError, emit_json


def configure(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("source (a cache, or a recording)")
    src.add_argument("--cache", help="cache directory written by `cuae data build`")
    src.add_argument("--split", default="val")
    src.add_argument("--index", type=int, nargs="*", default=[], help="sample indices within the split")
    src.add_argument("--count", type=int, default=0, help="render this many random samples (seeded)")
    src.add_argument("--seed", type=int, default=0)
    src.add_argument("--root", help="data root (maps/, train/) to cut a sample from a recording directly")
    src.add_argument("--file", help="recording path relative to --root")
    src.add_argument("--frame", type=int, help="t0 frame id")
    src.add_argument("--track", help="target track id (default: every target at --frame)")
    parser.add_argument("--predictions", help=".npz or .safetensors with xy (B, M, T, 2), prob (B, M), cov optional")
    parser.add_argument("--bundle", help="trajectory bundle directory: predict the samples and draw its modes")
    parser.add_argument("--view-m", type=float, default=None, help="half-width of the view in m")
    parser.add_argument("--out", required=True, help="PNG path (one sample) or directory (several)")


def _from_cache(args, cfg=None) -> list[tuple[dict, str]]:
    from dataclasses import replace

    from model.data.cache import open_split

    try:
        ds = open_split(args.cache, args.split)
    except ValueError as exc:
        raise UsageError(f"--cache {args.cache}: {exc}") from None
    if cfg is not None and replace(cfg, stride=1) != replace(ds.cfg, stride=1):
        raise UsageError(f"--bundle {args.bundle}: its sample config {cfg} differs from the cache's {ds.cfg}")
    idx = list(args.index)
    if args.count:
        rng = np.random.default_rng(args.seed)
        idx += rng.choice(len(ds), size=min(args.count, len(ds)), replace=False).tolist()
    if not idx:
        idx = [0]
    bad = [i for i in idx if not 0 <= i < len(ds)]
    if bad:
        raise UsageError(f"--index {bad[0]} out of range [0, {len(ds)}) for split {args.split!r}")
    arrays, meta = ds.get_arrays(np.asarray(idx))
    return [({k: v[j] for k, v in arrays.items()},
             f"{meta['file'][j]} track {meta['track_id'][j]} frame {meta['frame_id'][j]} (#{idx[j]})")
            for j in range(len(idx))]


def _from_recording(args, cfg=None) -> list[tuple[dict, str]]:
    from model.data.batch import SampleConfig
    from model.data.cache import map_path, recording_samples
    from model.data.interaction import TrackError, read_recording
    from model.data.lanelet2 import MapError, read_map

    if args.file is None or args.frame is None:
        raise UsageError("--root needs --file and --frame")
    root = Path(args.root)
    try:
        rec = read_recording(root / args.file)
        mp = map_path(root, rec.scenario)
        polylines = read_map(mp).polylines if mp is not None else None
    except (TrackError, MapError) as exc:
        raise UsageError(str(exc)) from None
    cfg = SampleConfig(stride=1) if cfg is None else cfg
    # cut only the requested frame: restrict the recording's sample grid to it
    arrays, meta = recording_samples(rec, polylines, cfg, only_frame=args.frame)
    rows = [j for j in range(len(meta["frame_id"])) if args.track is None or meta["track_id"][j] == args.track]
    if not rows:
        raise UsageError(f"--frame {args.frame} --track {args.track}: no fully observed target there in {args.file}")
    return [({k: v[j] for k, v in arrays.items()}, f"{args.file} track {meta['track_id'][j]} frame {args.frame}")
            for j in rows]


def _predictions(path: str, n: int):
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"--predictions {path}: no such file")
    if p.suffix == ".safetensors":
        from safetensors.numpy import load_file

        data = load_file(str(p))
    else:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    if "xy" not in data:
        raise UsageError(f"--predictions {path}: needs an 'xy' array (B, M, T, 2)")
    xy = data["xy"] if data["xy"].ndim == 4 else data["xy"][None]
    if len(xy) != n:
        raise UsageError(f"--predictions {path}: {len(xy)} rows for {n} samples")
    prob = data.get("prob")
    cov = data.get("cov")
    return xy, (prob if prob is None or prob.ndim == 2 else prob[None]), (cov if cov is None or cov.ndim == 5
                                                                         else cov[None])


def _load_bundle(path: str):
    from model.checkpoint import BundleError
    from model.trajectory.bundle import load_bundle

    try:
        return load_bundle(path)
    except (BundleError, OSError, ValueError) as exc:
        raise UsageError(f"--bundle {path}: {exc}") from None


def _predict(predictor, samples: list[tuple[dict, str]]):
    """Run the bundle on the samples (prior path); returns xy (B, M, T, 2), prob (B, M), cov (B, M, T, 2, 2)."""
    from model.data.batch import TrajectoryBatch

    stacked = {k: np.stack([s[k] for s, _ in samples]) for k in samples[0][0]}
    pred = predictor.predict(TrajectoryBatch.from_numpy(stacked))
    return pred.xy.numpy(), pred.prob.numpy(), pred.cov.numpy()


def run(args: argparse.Namespace) -> int:
    from model.viz.plot import render_sample

    if (args.cache is None) == (args.root is None):
        raise UsageError("give exactly one of --cache or --root")
    if args.predictions and args.bundle:
        raise UsageError("give at most one of --predictions or --bundle")
    predictor = _load_bundle(args.bundle) if args.bundle else None
    cfg = predictor.sample_config if predictor is not None else None
    samples = _from_cache(args, cfg) if args.cache else _from_recording(args, cfg)
    preds = _predictions(args.predictions, len(samples)) if args.predictions else None
    if predictor is not None:
        preds = _predict(predictor, samples)
    out = Path(args.out)
    paths = []
    for j, (sample, title) in enumerate(samples):
        path = out if (len(samples) == 1 and out.suffix == ".png") else out / f"sample_{j:03d}.png"
        kw = {}
        if preds is not None:
            xy, prob, cov = preds
            kw = {"pred_xy": xy[j], "pred_prob": None if prob is None else prob[j],
                  "pred_cov": None if cov is None else cov[j]}
        paths.append(str(render_sample(sample, path, title=f"{title}, speed {float(sample['speed']):.1f} m/s",
                                       view_m=args.view_m, **kw)))
    emit_json({"figures": paths})
    return 0
