"""Shared pieces of the train / fit-mixture / evaluate commands: common flags, dataset opening, image delegation."""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
from types import ModuleType
from typing import Any

from cuae_cli.common import UsageError

IMAGE_PREFIXES = ("celeba", "image")


def image_module(command: str) -> ModuleType | None:
    """cuae_cli.commands.image_<command> if the image helper provides it, else None."""
    try:
        return importlib.import_module(f"cuae_cli.commands.image_{command}")
    except ModuleNotFoundError:
        return None


def add_image_flags(parser: argparse.ArgumentParser, command: str) -> None:
    """Let the image domain add its own flags (duplicates of the common ones resolve to the last definition)."""
    mod = image_module(command)
    if mod is not None and hasattr(mod, "configure_extra"):
        parser.conflict_handler = "resolve"
        mod.configure_extra(parser)


def delegate_image(command: str, args: argparse.Namespace) -> int:
    mod = image_module(command)
    if mod is None:
        raise UsageError(f"image-domain `{command}` is not available (cuae_cli.commands.image_{command} missing)")
    return int(mod.run(args) or 0)


def add_data_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cache", help="sample cache directory built by `cuae data build`")
    parser.add_argument("--data", help="a sample cache directory, or a data root (maps/, train/) to build one from")
    parser.add_argument("--stride", type=int, default=1, help="frame stride when --data is a raw data root")


def is_cache_dir(path: Path) -> bool:
    mpath = path / "manifest.json"
    if not mpath.is_file():
        return False
    try:
        return "shards" in json.loads(mpath.read_text())
    except json.JSONDecodeError:
        return False


def cache_path(args: argparse.Namespace, default_cache: Path) -> Path:
    """The cache to read: --cache, --data when it is a cache, or a cache built from the raw root --data."""
    if args.cache:
        path = Path(args.cache)
        if not is_cache_dir(path):
            raise UsageError(f"--cache {path}: not a sample cache (manifest.json with shards missing)")
        return path
    if not args.data:
        raise UsageError("give --cache DIR (a built sample cache) or --data DIR (a cache or a raw data root)")
    data = Path(args.data)
    if not data.is_dir():
        raise UsageError(f"--data {data}: not a directory")
    if is_cache_dir(data):
        return data
    from model.data.batch import SampleConfig
    from model.data.cache import build_cache
    from model.data.split import SplitConfig

    if args.stride < 1:
        raise UsageError(f"--stride must be >= 1, got {args.stride}")
    try:
        build_cache(data, default_cache, SampleConfig(stride=args.stride), SplitConfig(), workers=1, progress=True)
    except ValueError as exc:
        raise UsageError(f"--data {data}: {exc}") from None
    return default_cache


def bundle_sample_config(bundle: Path) -> Any:
    """The SampleConfig in a trajectory bundle's config.json (None when it has none that parses)."""
    from model.data.batch import SampleConfig

    try:
        return SampleConfig(**json.loads((Path(bundle) / "config.json").read_text())["sample"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def open_split(cache: Path, split: str, sample: Any = None) -> Any:
    """A split of the cache. `sample` (a model's SampleConfig) narrows its batches to what the model was built for
    when the cache holds more (e.g. a `_compact` model on a cache cut with the paper's 64 neighbours / 128 segments:
    the 16 / 48 nearest within its radii, as in training); a cache that holds less is read as stored."""
    from model.data.cache import open_split as _open

    try:
        ds = _open(cache, split)
    except ValueError as exc:
        raise UsageError(f"--cache {cache}: {exc}") from None
    if sample is not None:
        try:
            ds.narrow(sample)
        except ValueError:  # the cache holds less than the model's config (or another layout): read as stored
            pass
    return ds


def set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)
