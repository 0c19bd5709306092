"""`cuae train --config celeba_*|image_*`: train an image model, fit its XP/CXP mixtures, write OUT/bundle."""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.commands.image_flags import add_common, data_config, positive, resolve_device, set_threads
from cuae_cli.common import UsageError, emit_json

QUICK_EPOCHS, QUICK_SAMPLES, QUICK_SECONDS = 1, 256, 60.0


def configure_extra(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds-budget", type=float, help="image: stop training after this many seconds")
    parser.add_argument("--crop", default=None, help="image: CelebA crop recipe (square | center148 | N)")


def configure(parser: argparse.ArgumentParser) -> None:
    add_common(parser)
    parser.add_argument("--no-fit-mixture", action="store_true")
    configure_extra(parser)


def run(args: argparse.Namespace) -> int:
    from model.image.configs import get_config
    from model.image.train import fit_mixtures, load_split, train, write_bundle

    try:
        cfg = get_config(args.config)
    except ValueError as exc:
        raise UsageError(f"--config: {exc}") from None
    positive(args, "epochs", "max_samples", "batch_size")
    set_threads(args)
    crop = getattr(args, "crop", None) or cfg.data.crop
    cfg.data = data_config(cfg.data.source, getattr(args, "data", None), crop)
    cfg.seed = int(getattr(args, "seed", 0) or 0)
    if getattr(args, "quick", False):
        cfg.epochs, cfg.data.max_samples, cfg.seconds_budget = QUICK_EPOCHS, QUICK_SAMPLES, QUICK_SECONDS
    for flag, attr in (("epochs", "epochs"), ("batch_size", "batch_size"), ("seconds_budget", "seconds_budget")):
        if getattr(args, flag, None) is not None:
            setattr(cfg, attr, getattr(args, flag))
    if getattr(args, "max_samples", None) is not None:
        cfg.data.max_samples = args.max_samples
    device = resolve_device(getattr(args, "device", "cpu"))
    out = Path(args.out or f"runs/{cfg.name}")
    try:
        train_set = load_split(cfg.data, "train", cfg.data.max_samples)
        state = train(cfg, train_set, out_dir=out, resume=bool(getattr(args, "resume", False)), device=device)
        state.model.cpu()
        xp = cxp = None
        if not getattr(args, "no_fit_mixture", False):
            xp, cxp = fit_mixtures(state.model, train_set, cfg)
        bundle = write_bundle(out / "bundle", state, cfg, train_set, xp, cxp)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    emit_json(
        {
            "bundle": str(bundle),
            "config": cfg.name,
            "domain": "image",
            "train_images": len(train_set),
            "epochs": state.epoch,
            "train_seconds": round(state.seconds, 1),
            "final": state.history[-1] if state.history else {},
            "mixtures": xp is not None,
        }
    )
    return 0
