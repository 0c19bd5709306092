"""`cuae evaluate --bundle B` for image bundles: reconstruction FID, sampling FID per method, faithfulness.

Protocol in model.image.evaluate. --fid-images sets n (default 250; --quick 16); --classifier-seconds > 0 trains the
attribute classifier for faithfulness on the training split first (0 skips it). Writes --out (default
B/eval_valid.json) and prints the same JSON as the last stdout line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cuae_cli.commands.image_flags import add_common, data_config, positive, resolve_device, set_threads
from cuae_cli.common import UsageError, emit_json


def configure_extra(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fid-images", type=int, help="image: FID set size n (reference and queries)")
    parser.add_argument("--methods", help="image: comma-separated inference methods (default: all in the bundle)")
    parser.add_argument(
        "--classifier-seconds",
        type=float,
        default=0.0,
        help="image: train the attribute classifier this long for faithfulness (0 = skip)",
    )


def configure(parser: argparse.ArgumentParser) -> None:
    add_common(parser)
    configure_extra(parser)


def run(args: argparse.Namespace) -> int:
    from model.checkpoint import BundleError
    from model.image.bundle import load_image_bundle
    from model.image.classifier import ClassifierConfig, train_classifier
    from model.image.evaluate import EvalProtocol, evaluate_predictor
    from model.image.fid import FIDError, InceptionFeatures
    from model.image.train import load_split

    positive(args, "fid_images", "max_samples")
    set_threads(args)
    try:
        pred = load_image_bundle(args.bundle, device=resolve_device(getattr(args, "device", "cpu")))
    except BundleError as exc:
        raise UsageError(f"--bundle: {exc}") from None
    methods = None
    if getattr(args, "methods", None):
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in methods if m not in pred.info["methods"]]
        if bad:
            raise UsageError(f"--methods: {bad} not in this bundle's methods {pred.info['methods']}")
    n = args.fid_images or getattr(args, "max_samples", None) or (16 if getattr(args, "quick", False) else 250)
    ds = pred.info.get("dataset", {})
    data = data_config(ds.get("source", "celeba"), getattr(args, "data", None), ds.get("crop", "square"))
    try:
        valid = load_split(data, "valid")
        clf = None
        if args.classifier_seconds and args.classifier_seconds > 0:
            train_set = load_split(data, "train")
            clf = train_classifier(
                train_set.images, train_set.attrs, ClassifierConfig(epochs=1, seconds_budget=args.classifier_seconds)
            )
        result = evaluate_predictor(
            pred, valid, InceptionFeatures(), EvalProtocol(n_images=n, seed=args.seed or 0), methods, clf
        )
    except (ValueError, FIDError) as exc:
        raise UsageError(str(exc)) from None
    result.update(
        {
            "bundle": str(args.bundle),
            "bundle_hash": pred.info["bundle_hash"],
            "domain": "image",
            "split": "valid",
            "feature_net": "FID-Inception default_1.pt",
        }
    )
    out = Path(getattr(args, "out", None) or Path(args.bundle) / "eval_valid.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    emit_json(result)
    return 0
