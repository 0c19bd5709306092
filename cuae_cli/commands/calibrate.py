"""`cuae calibrate --bundle B --cache C --split S`: fit the mode-weight temperature of a trajectory bundle.

The weights become w^(1/T) (model.trajectory.calibration), with T minimising the winner's categorical NLL on
--samples samples of split S drawn with --seed over all its recordings; the modes, their order and every
minADE/minFDE stay as they are. Fit on recordings you neither trained on nor report on (the Table I benchmark fits
on training recordings held out of training, never on the held-out recordings it scores). Rewrites the bundle
(inference.weight_temperature in its config, the fit in its metrics); prints the fit as the final JSON line.
--merge-radius-m R also sets inference.merge_radius_m (modes within R metres of each other at every step are served
as one, model.trajectory.mode_merge) before the fit, so T is fitted on the merged modes; 0 turns merging off.
--sigma-spread S likewise sets inference.sigma_spread (the decoded prior sigma points at mean +- S std; 0: the
training spread, the paper's sqrt(D)); choose S on held-out training recordings (python -m benchmarks.sigma_spread).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.commands.model_flags import add_data_flags, bundle_sample_config, cache_path, open_split, set_threads
from cuae_cli.common import UsageError, emit_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bundle", required=True, help="a trajectory bundle with weighted modes (+clusters, CXP, GMM)")
    add_data_flags(parser)
    parser.add_argument("--split", required=True, choices=["train", "val"],
                        help="the split to fit on (not the one you report, nor recordings the bundle trained on)")
    parser.add_argument("--samples", type=int, default=2000,
                        help="samples of the split to fit on: a seeded draw over all its recordings (all of it when "
                        "N is at least its size)")
    parser.add_argument("--seed", type=int, default=0, help="the seed of that draw")
    parser.add_argument("--merge-radius-m", type=float, default=None,
                        help="set the bundle's mode-merge radius in metres before the fit (0: off; default: keep)")
    parser.add_argument("--sigma-spread", type=float, default=None,
                        help="set the bundle's inference sigma-point spread in stds before the fit (0: the training "
                        "spread; default: keep)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")


def run(args: argparse.Namespace) -> int:
    from model.checkpoint import BundleError
    from model.trajectory.calibration import calibrate_bundle
    from model.trajectory.config import check_spread
    from model.trajectory.mode_merge import check_radius

    if args.samples < 1:
        raise UsageError(f"--samples must be >= 1, got {args.samples}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    if args.merge_radius_m is not None:
        try:
            check_radius(args.merge_radius_m)
        except ValueError:
            raise UsageError(f"--merge-radius-m must be a finite number >= 0 (metres), got {args.merge_radius_m}"
                             ) from None
    if args.sigma_spread is not None:
        try:
            check_spread(args.sigma_spread)
        except ValueError:
            raise UsageError(f"--sigma-spread must be a finite number >= 0 (stds), got {args.sigma_spread}") from None
    bundle = Path(args.bundle)
    set_threads(args.threads)
    ds = open_split(cache_path(args, bundle.parent / "cache"), args.split, bundle_sample_config(bundle))
    try:
        summary = calibrate_bundle(bundle, ds, args.samples, seed=args.seed, merge_radius_m=args.merge_radius_m,
                                   sigma_spread=args.sigma_spread)
    except (BundleError, ValueError) as exc:
        raise UsageError(f"--bundle {bundle}: {exc}") from None
    emit_json({"bundle": str(bundle), "split": args.split, **summary})
    return 0
