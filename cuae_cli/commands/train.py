"""`cuae train --config NAME`: train a trajectory variant (or delegate an image config to model.image).

Defaults are the paper's schedule (model.trajectory.config); --epochs / --max-samples / --batch-size override it
for small budgets and --quick runs a one-minute smoke budget. Writes OUT/checkpoints/{last,best}, OUT/log.csv and
OUT/bundle; CXP variants get their mixture fitted right after training (skip with --no-fit-mixture).
The last stdout line is a JSON summary.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cuae_cli.commands.model_flags import (
    IMAGE_PREFIXES,
    add_data_flags,
    add_image_flags,
    cache_path,
    delegate_image,
    open_split,
    set_threads,
)
from cuae_cli.common import UsageError, emit_json

QUICK_EPOCHS, QUICK_SAMPLES = 1, 256


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="variant name (e.g. tiny, cuae_clusters, gmm_cuae)")
    parser.add_argument("--out", help="run directory (default runs/<config>)")
    add_data_flags(parser)
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--max-samples", type=int, help="train on a fixed seeded subset of this many samples")
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--device", default="auto", help="auto (cuda if available), cpu, cuda, cuda:1, ...")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last")
    parser.add_argument("--init-from", metavar="BUNDLE",
                        help="warm start: the weights of a bundle or checkpoint of the same architecture, loss and "
                             "sample layout (a fresh optimizer and schedule)")
    parser.add_argument("--quick", action="store_true", help=f"{QUICK_EPOCHS} epoch on {QUICK_SAMPLES} samples")
    parser.add_argument("--val-samples", type=int, default=512, help="validation samples scored every epoch")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest on a shared CPU)")
    parser.add_argument("--no-fit-mixture", action="store_true", help="CXP variants: do not fit the mixture")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--compile", action="store_true",
                        help="trajectory models: torch.compile the fast path's temporal CNNs and polyline encoder "
                             "(same maths; 1.1-1.3x the eager fast path on CPU, benchmarks.train_speed, after a first "
                             "step that compiles; needs g++)")
    parser.add_argument("--precision", choices=("float32", "bfloat16"),
                        help="trajectory models: the training products (default: the config's, float32); bfloat16 "
                             "autocasts the encoder and decoder trunk (weights, latent heads, unroll and loss stay "
                             "float32; on an AVX512-BF16 CPU the step ran 1.15-1.6x, a whole run 1.1-1.2x and gave "
                             "a worse model in the one measured comparison: README)")
    add_image_flags(parser, "train")


def run(args: argparse.Namespace) -> int:
    if args.config.startswith(IMAGE_PREFIXES):
        return delegate_image("train", args)
    from model.trajectory.config import get_variant
    from model.trajectory.train import TrainOptions, train

    try:
        cfg = get_variant(args.config)
    except KeyError as exc:
        raise UsageError(f"--config: {exc.args[0]}") from None
    for flag in ("epochs", "max_samples", "batch_size"):
        value = getattr(args, flag)
        if value is not None and value < 1:
            raise UsageError(f"--{flag.replace('_', '-')} must be >= 1, got {value}")
    if args.compile:
        from model.trajectory.compiled import compiler_missing

        if missing := compiler_missing():
            raise UsageError(f"--compile: {missing}")
    set_threads(args.threads)
    out = Path(args.out or f"runs/{args.config}")
    cache = cache_path(args, out / "cache")
    train_ds = open_split(cache, "train", cfg.sample)
    try:
        val_ds = open_split(cache, "val", cfg.sample)
    except UsageError:  # e.g. a small simulated root with too few recordings for a held-out split
        print(f"note: {cache} has no 'val' split; training without per-epoch validation", flush=True)
        val_ds = None
    epochs, max_samples = args.epochs, args.max_samples
    if args.quick:
        epochs, max_samples = epochs or QUICK_EPOCHS, max_samples or QUICK_SAMPLES
    opts = TrainOptions(
        epochs=epochs, max_samples=max_samples, batch_size=args.batch_size, device=args.device, seed=args.seed,
        resume=args.resume, val_samples=args.val_samples, progress=not args.no_progress, init_from=args.init_from,
        compile=args.compile, precision=args.precision,
        data_manifest={"cache": str(cache), "cache_manifest_sha": _manifest_sha(cache)},
    )
    try:
        result = train(cfg, train_ds, val_ds, out, opts)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    summary = {"bundle": str(result.bundle), "best_bundle": str(result.best_bundle), "config": cfg.name,
               "train_samples": result.train_samples, "samples_per_s": result.samples_per_s,
               "epochs": len(result.history), "final": result.history[-1] if result.history else {}}
    if cfg.inference.method == "cxp" and not args.no_fit_mixture:
        from model.trajectory.fit_mixture import fit_bundle_mixture

        summary["mixture"] = fit_bundle_mixture(result.bundle, train_ds, seed=args.seed, progress=not args.no_progress)
        summary["mixture"].pop("loglik_history", None)
    emit_json(summary)
    return 0


def _manifest_sha(cache: Path) -> str:
    from model.checkpoint import file_sha256

    return file_sha256(cache / "manifest.json")
