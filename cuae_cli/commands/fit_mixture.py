"""`cuae fit-mixture --bundle B --cache D`: fit the CXP joint mixture of a trained bundle on its training split.

Shows a progress bar while collecting [posterior; prior] latent pairs and one line per EM iteration with the mean
log-likelihood; rewrites the bundle with the mixture. Image bundles go to
cuae_cli.commands.image_fit_mixture.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.commands.model_flags import (
    add_data_flags,
    add_image_flags,
    bundle_sample_config,
    cache_path,
    delegate_image,
    open_split,
    set_threads,
)
from cuae_cli.common import UsageError, emit_json


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bundle", required=True, help="bundle directory (e.g. runs/cxp_cuae_clusters/bundle)")
    add_data_flags(parser)
    parser.add_argument("--max-samples", type=int, help="training samples to collect pairs from (seeded subset)")
    parser.add_argument("--max-iter", type=int, default=100, help="EM iterations at most")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pairing", choices=["independent", "permutations", "index", "hungarian"],
                        help="posterior/prior pairing (default: the bundle config's inference.cxp_pairing); stored "
                        "in the bundle's config")
    parser.add_argument("--permutations", type=int, help="candidates of the 'permutations' pairing (default: config)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--no-progress", action="store_true")
    add_image_flags(parser, "fit_mixture")


def run(args: argparse.Namespace) -> int:
    from model.bundle import bundle_domain
    from model.checkpoint import BundleError

    bundle = Path(args.bundle)
    try:
        domain = bundle_domain(bundle)
    except BundleError as exc:
        raise UsageError(f"--bundle: {exc}") from None
    if domain == "image":
        return delegate_image("fit_mixture", args)
    from model.trajectory.fit_mixture import fit_bundle_mixture

    set_threads(args.threads)
    train_ds = open_split(cache_path(args, bundle.parent / "cache"), "train", bundle_sample_config(bundle))

    def on_iter(it: int, loglik: float) -> None:
        if not args.no_progress:
            print(f"EM iteration {it}: mean log-likelihood {loglik:.4f}", flush=True)

    try:
        summary = fit_bundle_mixture(bundle, train_ds, seed=args.seed, max_samples=args.max_samples,
                                     max_iter=args.max_iter, progress=not args.no_progress, on_iter=on_iter,
                                     pairing=args.pairing, n_permutations=args.permutations)
    except (BundleError, ValueError) as exc:
        raise UsageError(f"--bundle {bundle}: {exc}") from None
    emit_json({"bundle": str(bundle), **summary})
    return 0
