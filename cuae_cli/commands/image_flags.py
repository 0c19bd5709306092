"""Flags and helpers shared by the image commands."""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.common import UsageError
from model.image.configs import DEFAULT_CELEBA_ROOT, DataConfig


def add_common(parser: argparse.ArgumentParser) -> None:
    """The flags cuae_cli.commands.{train,fit_mixture,evaluate} define for every domain (for standalone use)."""
    parser.add_argument("--config")
    parser.add_argument("--out")
    parser.add_argument("--data")
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--max-samples", type=int)
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--bundle")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=1)


def resolve_device(device: str | None) -> str:
    import torch

    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: CUDA is not available on this machine")
    return device


def data_config(source: str, data: str | None, crop: str = "square") -> DataConfig:
    """The DataConfig for a run; --data must be a CelebA root in the official layout."""
    if source == "digits":
        return DataConfig(source="digits")
    root = data or DEFAULT_CELEBA_ROOT
    if not Path(root).is_dir():
        raise UsageError(f"--data {root}: not a directory (a CelebA root with images/ and list_attr_celeba.txt)")
    return DataConfig(source="celeba", root=str(root), crop=crop)


def positive(args: argparse.Namespace, *names: str) -> None:
    for name in names:
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {value}")


def set_threads(args: argparse.Namespace) -> None:
    import torch

    threads = getattr(args, "threads", None)
    if threads:
        torch.set_num_threads(int(threads))
