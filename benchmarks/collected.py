"""One prediction pass per bundle over the selection and held-out splits, cached: what calibration_fit and
mode_merge score again and again without running the model.

The selection split is table1_report's (6 training recordings held out of training, in its seeded order:
`table1_compact.open_data`), the held-out split the cache's `val` recordings. A collection is a dict of arrays, one
row per sample in that order, written atomically to `<work>/<key>_<split>.npz` with the split's size; the key hashes
the bundle's path and its manifest, so a bundle retrained at the same path is collected again, and a cache built for
more samples serves fewer. A bundle whose modes are tempered or merged already is refused: both benchmarks start
from the paper's weights and modes.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

STANDING_MPS = 0.5  # a target slower than this at t0 stands: its near-stationary modes lie centimetres apart
Collection = dict[str, np.ndarray]
# gather(predictor, dataset, n) -> the arrays of the first n samples of the dataset
Gather = Callable[[Any, Any, int], Collection]


def parse_bundles(items: list[str], prog: str) -> dict[str, Path]:
    """LABEL=PATH pairs, PATH a bundle or a table1_compact job directory (then its checkpoints/best, the model that
    table1_report scores); exit 2 with a line naming the item when one is malformed or has no bundle."""
    out: dict[str, Path] = {}
    for item in items:
        label, sep, path = item.partition("=")
        bundle = Path(path) / "checkpoints" / "best" if (Path(path) / "checkpoints" / "best").is_dir() else Path(path)
        if not sep or not label or not (bundle / "config.json").is_file():
            print(f"{prog}: --bundles {item!r}: need LABEL=BUNDLE_DIR (or a job directory with "
                  "checkpoints/best) with a config.json", file=sys.stderr, flush=True)
            raise SystemExit(2)
        out[label] = bundle
    return out


def open_split(cache: str, split: str, sample: Any) -> Any:
    """The dataset of `split` ("selection" or "val") in the order every collection takes it."""
    from benchmarks.table1_compact import open_data
    from model.data.cache import open_split as open_cache_split

    return open_data(cache, sample)[1] if split == "selection" else open_cache_split(cache, "val", sample=sample)


def standing(split: str, cache: str) -> np.ndarray:
    """True where the target of each sample of `split`, in the order collections take them, stands at t0 (one read
    of the speed column, the same for every bundle)."""
    ds = open_split(cache, split, None)
    speed = ds.ds.column("speed")[ds.indices] if split == "selection" else ds.column("speed")
    return np.asarray(speed) < STANDING_MPS


def refuse_fitted(bundle: Path, inference: Any) -> None:
    """ValueError when the bundle's weights are tempered or its modes merged already (fitted to its modes as they
    were): these benchmarks start from the paper's weights and modes."""
    if inference.weight_temperature != 1.0 or inference.merge_radius_m != 0.0:
        raise ValueError(f"{bundle}: its modes are tempered or merged already (T = {inference.weight_temperature}, "
                         f"merge radius {inference.merge_radius_m} m)")


def cache_key(bundle: Path) -> str:
    """The bundle's path and its manifest (every file's hash): a bundle retrained at the same path gets a new key."""
    manifest = bundle / "manifest.json"
    content = manifest.read_bytes() if manifest.is_file() else (bundle / "config.json").read_bytes()
    return hashlib.sha1(str(bundle.resolve()).encode() + b"\0" + content).hexdigest()[:12]


def cached_collection(bundle: Path, split: str, n: int, args: argparse.Namespace, gather: Gather) -> Collection:
    """`gather`'s arrays for the first n samples of `split` under the bundle's untempered, unmerged modes, from
    the cache in args.work when it holds enough samples, else from one prediction pass (then cached)."""
    from model.trajectory.bundle import load_bundle

    path = Path(args.work) / f"{cache_key(bundle)}_{split}.npz"
    if path.exists():
        with np.load(path) as cached:
            arrays = {k: cached[k] for k in cached.files if k != "total"}
            if len(next(iter(arrays.values()))) >= min(n, int(cached["total"])):
                return {k: v[:n] for k, v in arrays.items()}
    predictor = load_bundle(bundle)
    refuse_fitted(bundle, predictor.model.cfg.inference)
    ds = open_split(args.cache, split, predictor.model.cfg.sample)
    t0 = time.perf_counter()
    arrays = gather(predictor, ds, n)
    print(f"{bundle}: {split}, {size(arrays)} samples in {time.perf_counter() - t0:.0f} s", file=sys.stderr,
          flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez(tmp, **arrays, total=len(ds))
    tmp.replace(path)
    return arrays


def size(collection: Collection) -> int:
    return len(next(iter(collection.values())))


def bundle_splits(args: argparse.Namespace, gather: Gather, prog: str
                  ) -> Iterator[tuple[str, Path, Collection, Collection, tuple[np.ndarray, np.ndarray]]]:
    """Per --bundles item: (label, bundle, its selection and held-out collections (--selection-samples /
    --heldout-samples, 0: all), the standing flags of the samples collected); torch runs on --threads. A bundle
    that cannot be collected exits 2 with one line naming it."""
    bundles = parse_bundles(args.bundles, prog)
    torch.set_num_threads(args.threads)
    every = 10**9
    sel_standing, val_standing = standing("selection", args.cache), standing("val", args.cache)
    for label, bundle in bundles.items():
        try:
            sel = cached_collection(bundle, "selection", args.selection_samples or every, args, gather)
            val = cached_collection(bundle, "val", args.heldout_samples or every, args, gather)
        except ValueError as exc:  # a tempered or merged bundle: one line naming it, exit 2
            print(f"{prog}: --bundles {label}: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from exc
        yield label, bundle, sel, val, (sel_standing[:size(sel)], val_standing[:size(val)])


def add_split_flags(p: argparse.ArgumentParser, verb: str) -> None:
    """The flags every benchmark over the two splits shares: how many samples of each, resamples, threads."""
    p.add_argument("--selection-samples", type=int, default=0, help=f"{verb} this many (0: all)")
    p.add_argument("--heldout-samples", type=int, default=0, help=f"{verb} this many (0: all)")
    p.add_argument("--resamples", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)


def check_grid(p: argparse.ArgumentParser, flag: str, values: list[float], check: Callable[[float], float],
               unit: str) -> None:
    """Exit 2 through the parser, naming the flag, unless `check` accepts every value of the grid."""
    try:
        for value in values:
            check(value)
    except ValueError:
        p.error(f"{flag}: every value must be a finite number >= 0 ({unit}); got {values}")


def quick_sizes(args: argparse.Namespace) -> None:
    """--quick: 300 samples of each split, 50 resamples, results under NAME_quick."""
    args.selection_samples, args.heldout_samples, args.resamples = 300, 300, 50
    args.name = f"{args.name}_quick"
