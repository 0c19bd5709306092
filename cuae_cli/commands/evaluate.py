"""`cuae evaluate --bundle B --data D`: minADE6, minFDE6, miss rate, mixture- and winner-NLL at 1/2/3 s, weight
calibration, overall and per scenario, on the validation split. `--baseline constant_velocity` evaluates the
constant-velocity baseline with the same code. Prints a table, writes the JSON (--out, default
<bundle>/eval_<split>.json) and prints it as the last stdout line. Image bundles go to cuae_cli.commands.image_evaluate.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from cuae_cli.commands.model_flags import (
    add_data_flags,
    add_image_flags,
    cache_path,
    delegate_image,
    open_split,
    set_threads,
)
from cuae_cli.common import UsageError, emit_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bundle", help="bundle directory")
    parser.add_argument("--baseline", choices=["constant_velocity"], help="evaluate a baseline instead of a bundle")
    add_data_flags(parser)
    parser.add_argument("--split", default="val", choices=["val", "train"])
    parser.add_argument("--max-samples", type=int, help="evaluate a fixed seeded subset")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="results JSON path")
    parser.add_argument("--no-cxp-nll", action="store_true",
                        help="skip the CXP conditional-mixture NLL (it decodes C (2D+1) trajectories per sample)")
    parser.add_argument("--reliability-png", help="top-mode reliability diagram PNG (default: beside the results "
                        "JSON as <name>_reliability.png)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--quick", action="store_true", help="evaluate 256 samples")
    parser.add_argument("--no-progress", action="store_true")
    add_image_flags(parser, "evaluate")


def _predictor(args: argparse.Namespace):
    from model.checkpoint import BundleError
    from model.trajectory.bundle import load_bundle

    if args.baseline:
        from model.trajectory.baselines import ConstantVelocityPredictor

        return ConstantVelocityPredictor(), "constant_velocity"
    try:
        return load_bundle(args.bundle, device=args.device), args.bundle
    except BundleError as exc:
        raise UsageError(f"--bundle: {exc}") from None


def run(args: argparse.Namespace) -> int:
    if not args.bundle and not args.baseline:
        raise UsageError("give --bundle DIR or --baseline constant_velocity")
    if args.bundle:
        from model.bundle import bundle_domain
        from model.checkpoint import BundleError

        try:
            if bundle_domain(args.bundle) == "image":
                return delegate_image("evaluate", args)
        except BundleError as exc:
            raise UsageError(f"--bundle: {exc}") from None
    from model.trajectory.evaluate import evaluate_predictor, format_report

    set_threads(args.threads)
    predictor, label = _predictor(args)
    default_cache = Path(args.bundle).parent / "cache" if args.bundle else Path("runs/eval_cache")
    ds = open_split(cache_path(args, default_cache), args.split, getattr(predictor, "sample_config", None))
    max_samples = args.max_samples or (256 if args.quick else None)
    out = Path(args.out) if args.out else (Path(args.bundle) / f"eval_{args.split}.json" if args.bundle else None)
    png = args.reliability_png or (str(out.with_name(out.stem + "_reliability.png")) if out is not None else None)
    try:
        result = evaluate_predictor(predictor, ds, max_samples=max_samples, batch_size=args.batch_size,
                                    seed=args.seed, progress=not args.no_progress, scenarios=ds.scenarios,
                                    cxp_nll=not args.no_cxp_nll)
    except ValueError as exc:
        raise UsageError(f"evaluation of {label}: {exc}") from None
    if png is not None:
        from model.viz.reliability import plot_reliability

        cal = result["calibration"]
        result["calibration"]["reliability_png"] = str(plot_reliability(
            cal["top_mode_bins"], png, title=f"{label} ({args.split})", ece=result["overall"]["ece_top"],
            weighted=cal["weighted"]))
    result["model"] = predictor.info
    result["split"] = args.split
    print(format_report(result, f"{label} on {args.split} ({result['count']} samples)"), flush=True)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2, sort_keys=True, default=float))
        result["written"] = str(out)
    emit_json(result)
    return 0
