"""`cuae fit-mixture --bundle B` for image bundles: refit XP and CXP on the training split, rewrite the bundle."""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.commands.image_flags import add_common, data_config, positive, set_threads
from cuae_cli.common import UsageError, emit_json


def configure_extra(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--components", type=int, help="image: mixture components C (default: the bundle's, 10)")
    parser.add_argument("--encodings", choices=["samples", "means"],
                        help="image: fit XP/CXP on sampled posterior/prior encodings or on their means (default: the "
                             "bundle's)")


def configure(parser: argparse.ArgumentParser) -> None:
    add_common(parser)
    parser.add_argument("--max-iter", type=int)
    configure_extra(parser)


def run(args: argparse.Namespace) -> int:
    from model.checkpoint import BundleError, read_manifest
    from model.image.bundle import load_image_bundle
    from model.image.configs import TrainConfig
    from model.image.cvae import CVAEConfig
    from model.image.train import TrainState, fit_mixtures, load_split, write_bundle

    positive(args, "max_samples", "max_iter", "components")
    set_threads(args)
    path = Path(args.bundle)
    try:
        pred = load_image_bundle(path)
        manifest = read_manifest(path)
    except BundleError as exc:
        raise UsageError(f"--bundle: {exc}") from None
    ds = pred.info.get("dataset", {})
    cfg = TrainConfig(
        name=pred.info["name"],
        model=CVAEConfig.from_dict(pred.model.cfg.to_dict()),
        expost=pred.expost_cfg,
        seed=int(getattr(args, "seed", 0) or 0),
    )
    cfg.data = data_config(ds.get("source", "celeba"), getattr(args, "data", None), ds.get("crop", "square"))
    if getattr(args, "max_iter", None):
        cfg.expost.max_iter = args.max_iter
    if getattr(args, "components", None):
        cfg.expost.n_components = args.components
    if getattr(args, "encodings", None):
        cfg.expost.encodings = args.encodings
    try:
        train_set = load_split(cfg.data, "train", getattr(args, "max_samples", None))
        xp, cxp = fit_mixtures(pred.model, train_set, cfg)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    extra = manifest.get("extra", {})
    state = TrainState(
        pred.model,
        None,
        None,
        None,
        extra.get("epochs", 0),
        extra.get("history", []),  # type: ignore[arg-type]
        extra.get("train_seconds", 0.0),
    )
    out = Path(getattr(args, "out", None) or path)
    write_bundle(out, state, cfg, train_set, xp, cxp, extra={"refit_on": len(train_set)})
    emit_json(
        {
            "bundle": str(out),
            "domain": "image",
            "train_images": len(train_set),
            "xp": {"n_iter": xp.n_iter, "converged": xp.converged, "loglik": xp.loglik_history[-1:]},
            "cxp": {"n_iter": cxp.n_iter, "converged": cxp.converged, "loglik": cxp.loglik_history[-1:]},
        }
    )
    return 0
