"""A benchmark with a known answer: every Table I row on simulated junctions whose true route probabilities are known.

    python -m benchmarks.known_truth [--root /work/runs/known_truth] [--budget-min 25] [--workers 2] [--quick]

Data (model.data.simulate, licence-free): `--minutes` of intersection, roundabout and merge traffic per scenario in
60 s recordings; every approach has stated route probabilities (simulate.ROUTE_PROBS) and the last recording of each
scenario is the test set, forked at every t0 (frame_id % 20 == 0) into the true alternatives, one rollout per route
still open. The cache (stride 5) holds them for its test samples; training uses the other recordings.

Every trained row of Table I (benchmarks.paper_figures.PAPER_TABLE1) is trained under the same budget: with
`--backbone compact` the `<row>_compact` config, by default the row with the `tiny` encoder and decoder (its latent,
sampling, loss and inference kept). The CXP rows train nothing: they are an inference method over their +clusters
row's model (as in the paper and benchmarks.table1_compact), whose mixture is then fitted (EM <= `--cxp-iter`
iterations). `--workers` processes (one torch thread each) share the rows; each trained model gets workers x
`--budget-min` / (trained models) minutes of training wall time, in epochs of `--train-samples` samples drawn
without repeats from the whole training split, Adam lr `--lr` constant, or with `--lr-schedule cosine` decayed to
`--lr-min` over the epochs a short probe run says fit the row's slot (`cosine_epochs`); `--precision bfloat16`
trains every row with its encoder's and decoder trunk's products under bfloat16 autocast (TrainConfig.precision;
scoring stays float32; at batch 32 with the wide view it measured no faster step, see README). Each row, a
constant-velocity baseline (floor) and a perfect route classifier (the true alternatives with their true weights;
ceiling) are scored on the same test samples by model.trajectory.known_truth: route recall, route-weight total
variation, the true-distribution NLL at 3 s, minADE/minFDE against the observed future, overall and on the multimodal
samples.

Resumable row by row: benchmarks/results/known_truth.json (NAME.json with `--name NAME`) gets each finished row (a
row already there with the same budget is skipped). The training budget is cumulative over a row's checkpoint:
`--extend` with a larger `--budget-min` trains every model of the stored run on to the new budget and scores every
row again (the earlier figures are kept under `extended_from`). Writes known_truth.md (table, claims; with
`--report-only --compare OTHER` also every row paired against the same row of the stored run OTHER) and
known_truth.png (one intersection sample: the true alternatives with their probabilities beside every row's modes
with their weights). Runs live under --root, outside the repository.

Choosing a setting without the test samples: `--validate-on ROOT2` scores the stored run's trained rows on the
forked recordings of another known-truth root (simulated with another `--seed`) and stores them under
`validation.<ROOT2's name>`, with `--compare OTHER` paired against OTHER's validation of the same root. Session 14
chose the sample view this way (`--map-segments 96 --map-radius-m 50 --neighbour-radius-m 100` instead of the
compact backbone's 48 segments within 30 m and 16 neighbours within 50 m: the same network, a wider view of the
scene; known_truth_view_compact.json / known_truth_view_wide.json). `--data-only` makes such a root: `--root R13
--seed 13 --minutes 2 --recording-s 30 --data-only`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import RESULTS_DIR, claim, environment, locked, resume_results, write_atomic, write_result
from benchmarks.paper_figures import TRAINED_FROM

DEFAULT_ROOT = "/work/runs/known_truth"
CACHE_STRIDE = 5
ALT_STRIDE = 20
FIGURE_SCENARIO = "Sim_Intersection"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default=DEFAULT_ROOT, help="data, cache and runs (outside the repository)")
    p.add_argument("--minutes", type=float, default=3.0, help="simulated minutes per scenario (last one: test)")
    p.add_argument("--seed", type=int, default=12)
    p.add_argument("--train-seed", type=int, default=None,
                   help="seed of the models' initialisation, batch order and CXP fit (default: --seed); another "
                        "value trains a replicate on the same data, to measure the spread between training runs")
    p.add_argument("--recording-s", type=float, default=60.0, help="seconds per recording (the last one: test)")
    p.add_argument("--alt-stride", type=int, default=ALT_STRIDE, help="t0 grid of the forked test samples")
    p.add_argument("--redraws", type=int, default=0,
                   help="rollouts per route of each forked test sample with the car's hidden behaviour drawn again "
                        "(scored as the rollout recall and rollout NLL beside the one-rollout figures)")
    p.add_argument("--extra-train", nargs="*", default=[], metavar="ROOT",
                   help="other known-truth roots (simulated with other --seed, e.g. by --data-only) whose training "
                        "recordings join this root's training split; their forked test recordings do not "
                        "(--validate-on refuses a root named here)")
    p.add_argument("--scenarios", nargs="*", default=["intersection", "roundabout", "merge"],
                   help="simulated scenarios (the figure shows an intersection sample)")
    p.add_argument("--budget-min", type=float, default=None,
                   help="training wall minutes for all rows together (default 15; --quick: 0.3)")
    p.add_argument("--train-samples", type=int, default=600,
                   help="training samples per epoch, drawn without repeats from the whole training split")
    p.add_argument("--workers", type=int, default=1,
                   help="training processes (one torch thread each) sharing the rows; each trained model gets "
                        "workers x budget-min / models minutes")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)  # a child of --workers
    p.add_argument("--stop-share", type=float, default=0.8,
                   help="a row stops after the epoch that crosses this share of its wall-time slot")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-schedule", choices=["constant", "cosine"], default="constant",
                   help="constant: --lr throughout; cosine: from --lr down to --lr-min over the epochs that fit the "
                        "row's share of its slot at the speed a short probe run measures (fixed per row once "
                        "measured, kept beside its checkpoint)")
    p.add_argument("--cosine-epochs", type=int, default=None,
                   help="with --lr-schedule cosine: this many epochs instead of what the probe fits into the slot "
                        "(the slot stays the time guard), e.g. a replicate of another run's schedule")
    p.add_argument("--lr-min", type=float, default=1e-5, help="the cosine schedule's last learning rate")
    p.add_argument("--name", default=None,
                   help="results file name (benchmarks/results/NAME.json; default known_truth, --quick "
                        "known_truth_quick)")
    p.add_argument("--eval-samples", type=int, default=0, help="test samples (0: every forked test sample)")
    p.add_argument("--cxp-iter", type=int, default=30)
    p.add_argument("--cxp-samples", type=int, default=1000)
    p.add_argument("--backbone", choices=["tiny", "compact"], default="tiny",
                   help="tiny: the row with the tiny encoder/decoder; compact: the <row>_compact config (the "
                        "committed run)")
    p.add_argument("--rows", nargs="*", help="only these variants (default: every Table I row)")
    p.add_argument("--map-segments", type=int, default=None,
                   help="map segments a sample keeps, nearest first (default: the backbone's; at most the cache's 128)")
    p.add_argument("--map-radius-m", type=float, default=None,
                   help="map radius of a sample (default: the backbone's; at most the cache's 50 m)")
    p.add_argument("--neighbour-radius-m", type=float, default=None,
                   help="neighbour radius of a sample (default: the backbone's; at most the cache's 100 m)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--train-sigma-spread", type=float, default=None, metavar="S",
                   help="train the sigma rows with their posterior sigma points S stds from the mean "
                        "(sampling.sigma_lambda = S^2 - D; default: the row's, sqrt(D)); the decoded prior points "
                        "are then at S too unless benchmarks.known_truth_spread chooses another")
    p.add_argument("--precision", choices=["float32", "bfloat16"], default="float32",
                   help="training products of every row (TrainConfig.precision; bfloat16: autocast of the encoder "
                        "and decoder trunk, scoring stays float32)")
    p.add_argument("--compile", action="store_true",
                   help="train with the compiled fast path (model.trajectory.compiled; same maths, needs g++)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run (~1 min): 30 s of intersection traffic, 2 rows, tiny budget, own files")
    p.add_argument("--fresh", action="store_true", help="discard stored rows of another budget")
    p.add_argument("--extend", action="store_true",
                   help="raise the training budget of the stored run in the same --root: every row resumes its "
                        "checkpoint, trains up to the new budget (cumulative) and is scored again")
    p.add_argument("--rescore", action="store_true",
                   help="score every row of the stored run again without training further (its models are "
                        "trained to the budget already), e.g. for the per-sample figures of the paired claims")
    p.add_argument("--report-only", action="store_true", help="rewrite markdown and figure from the JSON")
    p.add_argument("--data-only", action="store_true",
                   help="simulate and cache --root's recordings, then stop (e.g. a validation root: --seed 13)")
    p.add_argument("--validate-on", metavar="ROOT",
                   help="score the stored run's trained rows on the forked recordings of another known-truth root "
                        "(simulated with another --seed: a validation set for choosing a setting, so that the run's "
                        "own test samples never choose), stored under validation.<ROOT's name>")
    p.add_argument("--compare", metavar="NAME",
                   help="with --report-only: pair every row with the same row of the stored run NAME on the same "
                        "test samples (paired-bootstrap 95 %% intervals), stored under vs.NAME and tabled; with "
                        "--validate-on: the same on NAME's validation of that root")
    args = p.parse_args(argv)
    if args.cosine_epochs is not None and (args.lr_schedule != "cosine" or args.cosine_epochs < 1):
        p.error("--cosine-epochs needs --lr-schedule cosine and a positive count")
    if args.train_sigma_spread is not None and not (math.isfinite(args.train_sigma_spread)
                                                    and args.train_sigma_spread > 0):
        p.error(f"--train-sigma-spread: {args.train_sigma_spread} must be a finite number of stds > 0")
    return args


def budget_of(args: argparse.Namespace, rows: list[str]) -> dict[str, Any]:
    if args.quick:
        args.scenarios, args.recording_s = ["intersection"], 15.0
        args.minutes, args.train_samples, args.eval_samples = 0.5, 32, 48
        args.budget_min = 0.3 if args.budget_min is None else args.budget_min
        args.cxp_iter, args.cxp_samples = 5, 64
    args.budget_min = 15.0 if args.budget_min is None else args.budget_min
    trained = [r for r in rows if r not in TRAINED_FROM]
    return {"mode": "quick" if args.quick else "cpu", "backbone": args.backbone,
            "training_wall_min_all_rows": args.budget_min, "workers": args.workers,
            "trained_models": len(trained), "shared_models": {r: TRAINED_FROM[r] for r in rows if r in TRAINED_FROM},
            "training_wall_s_per_row": round(per_model_s(args, rows), 1),
            "stop_after_epoch_crossing_share": args.stop_share,
            "train_samples_per_epoch": args.train_samples, "batch_size": args.batch_size, "lr": args.lr,
            "lr_schedule": args.lr_schedule, **({"lr_min": args.lr_min} if args.lr_schedule == "cosine" else {}),
            "eval_samples": args.eval_samples or "all forked test samples",
            "cxp_em_iter": args.cxp_iter, "cxp_fit_samples": args.cxp_samples, "seed": args.seed,
            **({"train_seed": args.train_seed} if train_seed(args) != args.seed else {}),
            **({"cosine_epochs": args.cosine_epochs} if args.cosine_epochs else {}),
            "minutes_per_scenario": args.minutes, "scenarios": list(args.scenarios),
            "recording_s": args.recording_s, "cache_stride": CACHE_STRIDE, "alternatives_stride": args.alt_stride,
            "epochs": "rounds of train_samples_per_epoch drawn without repeats from the whole training split",
            "process": f"{args.workers} process(es), {args.threads} torch thread(s) each",
            **({"compiled": True} if args.compile else {}),
            **({"train_precision": args.precision} if args.precision != "float32" else {}),
            **({"train_sigma_spread": args.train_sigma_spread} if args.train_sigma_spread is not None else {}),
            **({"sample_view": sample_view(args)} if sample_view(args) else {})}


def train_seed(args: argparse.Namespace) -> int:
    """The training seed: --train-seed, else --seed (the data's)."""
    return args.seed if args.train_seed is None else args.train_seed


def sample_view(args: argparse.Namespace) -> dict[str, Any]:
    """The SampleConfig fields the view flags override (empty when none is given)."""
    view = {"max_segments": args.map_segments, "map_radius_m": args.map_radius_m,
            "neighbour_radius_m": args.neighbour_radius_m}
    return {k: v for k, v in view.items() if v is not None}


EXTENDABLE = ("training_wall_min_all_rows", "training_wall_s_per_row")  # budget fields --extend may raise


def extend_results(stored: dict[str, Any], budget: dict[str, Any]) -> dict[str, Any]:
    """The stored run under a larger training budget: its data, references and summed run wall time are kept, its
    rows are emptied (each is trained on from its checkpoint and scored again), and the earlier budget is recorded.
    SystemExit when anything but the training budget differs, or the budget does not grow."""
    old = stored.get("budget", {})
    differs = sorted(k for k in set(old) | set(budget) if k not in EXTENDABLE and old.get(k) != budget.get(k))
    if differs:
        raise SystemExit(f"--extend: the stored run differs in {differs}, not only in its training budget")
    if budget["lr_schedule"] == "cosine":
        raise SystemExit("--extend: a cosine schedule's length is fixed when a row starts; run a fresh --root")
    if budget["training_wall_s_per_row"] <= old["training_wall_s_per_row"]:
        raise SystemExit(f"--extend: the budget {budget['training_wall_min_all_rows']} min is not larger than the "
                         f"stored run's {old['training_wall_min_all_rows']} min")
    earlier = {"budget_min": old["training_wall_min_all_rows"], "run_wall_s": stored.get("run_wall_s"),
               "rows": {n: {k: r.get(k) for k in ("train_s", "epochs", "route_recall", "weight_tv", "true_nll")}
                        for n, r in stored.get("rows", {}).items()}}
    return {**stored, "budget": budget, "rows": {}, "wall_s": 0.0,
            "extended_from": [*stored.get("extended_from", []), earlier]}


def rescore_results(stored: dict[str, Any], budget: dict[str, Any]) -> dict[str, Any]:
    """The stored run with its rows emptied, to be scored again under the same budget (no model trains further:
    each checkpoint already holds its share). SystemExit when the budget differs."""
    if stored.get("budget") != budget:
        raise SystemExit("--rescore: the stored run was made under another budget; pass the same arguments")
    # the references are scored again too; comparisons with other runs are made again from the new rows
    rest = {k: v for k, v in stored.items() if k not in ("references", "vs")}
    # each row keeps the wall time of the run that trained it (a rescore's own time goes to rescore_wall_s)
    trained = {**stored.get("trained_row_wall_s", {}),
               **{n: r["row_wall_s"] for n, r in stored.get("rows", {}).items() if "row_wall_s" in r}}
    return {**rest, "rows": {}, "trained_row_wall_s": trained}


def checkpoint_history(run_dir: Path) -> list[dict[str, Any]]:
    """The epoch rows of `run_dir`'s last checkpoint ([] if none)."""
    state = run_dir / "checkpoints" / "last" / "train_state.json"
    return json.loads(state.read_text()).get("history", []) if state.is_file() else []


def seconds_of(history: list[dict[str, Any]]) -> float:
    """The sum of a checkpoint history's epoch wall times."""
    return float(sum(row.get("epoch_s", 0.0) for row in history))


def trained_seconds(run_dir: Path) -> float:
    """Training seconds already in `run_dir`'s last checkpoint (the sum of its epochs' wall times; 0 if none)."""
    return seconds_of(checkpoint_history(run_dir))


def per_model_s(args: argparse.Namespace, rows: list[str]) -> float:
    """Training wall seconds per trained model: the workers share budget-min of wall time (the CXP rows train
    nothing: they reuse their +clusters row's model)."""
    trained = [r for r in rows if r not in TRAINED_FROM]
    return 60.0 * args.budget_min * args.workers / max(len(trained), 1)


# ------------------------------------------------------------------------------------------------ data


def ensure_data(root: Path, args: argparse.Namespace) -> tuple[Path, dict[str, Any]]:
    """Simulate the known-truth root and build its cache (test split = the forked recordings), unless present."""
    from model.data.batch import SampleConfig
    from model.data.cache import build_cache
    from model.data.simulate import simulate
    from model.data.split import SplitConfig

    data, cache = root / "data", root / "cache"
    summary_path = data / "simulate.json"
    wanted = {"minutes": args.minutes, "seed": args.seed, "recording_s": args.recording_s, "stride": args.alt_stride,
              "scenarios": list(args.scenarios), **({"redraws": args.redraws} if args.redraws else {})}
    if not summary_path.exists():
        t = time.perf_counter()
        quick = {"warmup_s": 5.0} if args.quick else {}
        summary = simulate(data, minutes=args.minutes, seed=args.seed, known_truth=True, test_files=1,
                           recording_s=args.recording_s,
                           stride=args.alt_stride, scenarios=tuple(args.scenarios), redraws=args.redraws, **quick)
        summary["seconds"] = round(time.perf_counter() - t, 1)
        summary["arguments"] = wanted
        summary_path.write_text(json.dumps(summary, indent=1) + "\n")
    summary = json.loads(summary_path.read_text())
    if args.extra_train and summary.get("arguments", wanted) == wanted:  # added once, to a root without any
        summary = add_extra_training(data, [Path(r) for r in args.extra_train], summary, args.seed)
        summary_path.write_text(json.dumps(summary, indent=1) + "\n")
    wanted.update(extra_train_arguments(args))
    if summary.get("arguments", wanted) != wanted:
        raise SystemExit(f"{summary_path}: simulated with {summary['arguments']}, this run asks for {wanted}; "
                         "use another --root")
    test_files = tuple(sorted(str(p.relative_to(data)).replace("_alternatives.npz", ".csv")
                              for p in data.glob("train/*/*_alternatives.npz")))
    if not test_files:
        raise SystemExit(f"{data}: no *_alternatives.npz (simulate with known_truth)")
    t = time.perf_counter()
    manifest = build_cache(data, cache, SampleConfig(stride=CACHE_STRIDE), SplitConfig(val_files=test_files),
                           workers=1, progress=False)
    return cache, {"root": str(data), "simulate": summary, "test_files": list(test_files),
                   "cache_counts": manifest["counts"], "cache_build_s": round(time.perf_counter() - t, 1)}


def extra_train_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The part of a root's stated arguments that names its extra training roots (by name and seed)."""
    if not args.extra_train:
        return {}
    seeds = [json.loads((Path(r) / "data" / "simulate.json").read_text())["seed"] for r in args.extra_train]
    return {"extra_train": [{"root": Path(r).name, "seed": s} for r, s in zip(args.extra_train, seeds, strict=True)]}


def extra_training_seeds(summary_path: Path) -> dict[int, str]:
    """Seed -> root name of the simulations whose training recordings --extra-train copied into a known-truth root
    (its data/simulate.json's extra_train; {} without any)."""
    if not summary_path.is_file():
        return {}
    return {e["seed"]: e["root"] for e in json.loads(summary_path.read_text()).get("extra_train", [])}


def add_extra_training(data: Path, extra_roots: list[Path], summary: dict[str, Any], seed: int) -> dict[str, Any]:
    """Copy the training recordings (and their route sidecars) of other simulations into `data`'s training split:
    extra root i's vehicle_tracks_NNN becomes vehicle_tracks_<1000 (i + 1) + NNN>; its forked test recordings (those
    with alternatives) stay out. Each root must be a known-truth simulation of the same scenarios with its own seed.
    Returns `summary` with the copies stated (extra_train) and added to its arguments."""
    stated, seeds = [], {seed}
    for i, extra in enumerate(extra_roots):
        info_path = extra / "data" / "simulate.json"
        if not info_path.is_file():
            raise SystemExit(f"--extra-train {extra}: no data/simulate.json (simulate it with --data-only first)")
        info = json.loads(info_path.read_text())
        if info["seed"] in seeds:
            raise SystemExit(f"--extra-train {extra}: seed {info['seed']} is already in the data (use another seed)")
        seeds.add(info["seed"])
        if sorted(info["scenarios"]) != sorted(summary["scenarios"]):
            raise SystemExit(f"--extra-train {extra}: scenarios {sorted(info['scenarios'])} differ from "
                             f"{sorted(summary['scenarios'])}")
        copied = 0
        for csv in sorted((extra / "data" / "train").glob("*/vehicle_tracks_*.csv")):
            number = re.fullmatch(r"vehicle_tracks_(\d+)\.csv", csv.name)
            if number is None or csv.with_name(csv.stem + "_alternatives.npz").exists():
                continue
            target = data / "train" / csv.parent.name / f"vehicle_tracks_{1000 * (i + 1) + int(number[1])}.csv"
            shutil.copyfile(csv, target)
            routes = csv.with_name(csv.stem + "_routes.json")
            if routes.is_file():
                shutil.copyfile(routes, target.with_name(target.stem + "_routes.json"))
            copied += 1
        stated.append({"root": extra.name, "seed": info["seed"], "minutes": info["minutes"], "recordings": copied})
    arguments = {**summary["arguments"], "extra_train": [{"root": s["root"], "seed": s["seed"]} for s in stated]}
    return {**summary, "extra_train": stated, "arguments": arguments}


# ------------------------------------------------------------------------------------------------ rows


PROBE_SAMPLES = 960  # samples per epoch of the probe run that measures a row's speed for its cosine schedule


def cosine_epochs(cfg, train_ds, out: Path, args: argparse.Namespace, budget_s: float) -> dict[str, Any]:
    """The cosine schedule of a row: as many epochs of --train-samples as fit `budget_s` at the steady training speed
    of a probe run (the same config, two epochs of PROBE_SAMPLES, discarded; its second epoch is timed, since the
    first carries the one-time costs of a fresh process and model: in the first version, which timed one epoch of
    480 samples, the K=6 rows planned 15 epochs where the constant-lr run had reached 22 in the same time). Measured
    once and stored beside the row's runs (cosine_schedule.json), so a resumed row keeps its schedule. With
    --cosine-epochs the count is given instead and no probe runs."""
    path = out / "cosine_schedule.json"
    if path.is_file():
        return json.loads(path.read_text())
    if args.cosine_epochs:
        schedule = {"epochs": args.cosine_epochs, "fixed": True, "budget_s": round(budget_s, 1)}
    else:
        schedule = probed_schedule(cfg, train_ds, args, budget_s)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(schedule, indent=2))
    return schedule


def probed_schedule(cfg, train_ds, args: argparse.Namespace, budget_s: float) -> dict[str, Any]:
    """As many epochs of --train-samples as fit `budget_s` at the speed of the probe run's second epoch."""
    import tempfile

    from model.trajectory.train import TrainOptions, train

    probe = cfg.replace(train=dataclasses.replace(cfg.train, epochs=2, round_samples=PROBE_SAMPLES))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        options = TrainOptions(seed=train_seed(args), val_samples=0, progress=False, device="cpu",
                               compile=args.compile)
        history = train(probe, train_ds, None, Path(tmp), options).history
    epoch_s = history[-1]["epoch_s"] * args.train_samples / PROBE_SAMPLES
    schedule = {"epochs": max(1, int(budget_s / epoch_s)), "probe_epoch_s": round(history[-1]["epoch_s"], 2),
                "probe_samples_per_s": round(PROBE_SAMPLES / history[-1]["epoch_s"], 1),
                "probe_s": round(time.perf_counter() - t0, 1), "budget_s": round(budget_s, 1)}
    return schedule


def with_cosine(cfg, epochs: int, lr_min: float):
    return cfg.replace(train=dataclasses.replace(cfg.train, epochs=epochs, schedule="cosine", lr_min=lr_min))


def shared_model_config(cfg, source_row: dict[str, Any], args: argparse.Namespace):
    """A CXP row's config over its +clusters row's trained model: with the schedule that model was trained under
    (a cosine schedule is part of the trained config, and rebundle refuses any training difference)."""
    schedule = source_row.get("cosine_schedule")
    return with_cosine(cfg, schedule["epochs"], args.lr_min) if schedule else cfg


def row_config(name: str, args: argparse.Namespace):
    from model.trajectory.config import VARIANTS, get_variant

    if args.backbone == "compact" and f"{name}_compact" in VARIANTS:
        cfg, backbone = VARIANTS[f"{name}_compact"], f"{name}_compact"
    else:
        tiny = get_variant("tiny")
        cfg, backbone = get_variant(name).replace(encoder=tiny.encoder, decoder=tiny.decoder), "tiny encoder+decoder"
    # the same schedule for every row and backbone: epochs of the fixed subset, constant lr, the wall-time stop
    # (the compact configs' own rounds of 40,000 samples and plateau stop are for the real-data Table I)
    train = dataclasses.replace(cfg.train, epochs=10_000, max_samples=0, round_samples=args.train_samples,
                                batch_size=args.batch_size, lr=args.lr, milestones=(), gamma=0.5,
                                schedule="milestones", precision=args.precision)
    if args.train_sigma_spread is not None and cfg.sampling.method == "sigma":  # the UT's lambda, wider or narrower
        lam = args.train_sigma_spread**2 - cfg.latent.dim
        cfg = cfg.replace(sampling=dataclasses.replace(cfg.sampling, sigma_lambda=lam))
        backbone += f" (sigma spread {args.train_sigma_spread:g})"
    view = sample_view(args)
    if view:  # the same network over a wider (or narrower) view of the scene
        cfg = cfg.replace(sample=dataclasses.replace(cfg.sample, **view))
        backbone += " (" + ", ".join(f"{k} {v:g}" for k, v in view.items()) + ")"
    return cfg.replace(name=name, train=train), backbone


def figure_sample(ds, indices: np.ndarray) -> int:
    """The intersection test sample with the most distinct alternatives, the most spread-out ones first."""
    from model.trajectory.known_truth import alternatives_tensors

    sel = indices[np.asarray([s == FIGURE_SCENARIO for s in ds.scenarios[indices]])]
    if len(sel) == 0:
        sel = indices
    alt = alternatives_tensors(ds.get_alternatives(sel))
    valid = alt["alt_valid"].numpy()
    end = alt["alt_xy"][:, :, -1].numpy()  # (n, R, 2)
    gap = np.linalg.norm(end[:, :, None] - end[:, None], axis=-1)
    pair = valid[:, :, None] & valid[:, None] & ~np.eye(valid.shape[1], dtype=bool)[None]
    spread = np.where(pair, gap, np.inf).min(axis=(1, 2))
    spread = np.where(np.isfinite(spread), spread, 0.0)
    return int(sel[np.lexsort((-spread, -valid.sum(1)))[0]])


def _modes_for_figure(pred, k: int) -> dict[str, Any]:
    xy = pred.xy[k].double().numpy()
    keep = np.isfinite(xy).all(axis=(1, 2))
    return {"xy": np.round(xy[keep], 2).tolist(), "prob": np.round(pred.prob[k].double().numpy()[keep], 4).tolist()}


def score(predict, ds, idx: np.ndarray, fig_index: int) -> dict[str, Any]:
    from model.trajectory.known_truth import alternatives_tensors, evaluate_known_truth

    t = time.perf_counter()
    res = evaluate_known_truth(predict, ds, idx)
    res["eval_s"] = round(time.perf_counter() - t, 1)
    batch = ds.get_batch(np.asarray([fig_index]))
    alt = alternatives_tensors(ds.get_alternatives(np.asarray([fig_index])))
    res["figure_modes"] = _modes_for_figure(predict(batch, alt), 0)
    return res


def runs_dir(args: argparse.Namespace) -> Path:
    return Path(args.root) / ("runs_quick" if args.quick else "runs")


def run_row(name: str, label: str, args, cache: Path, idx, fig_index, per_row_s: float,
            source_row: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train one row (resuming its last epoch checkpoint), or for a CXP row take its +clusters row's trained model
    (`source_row`, already scored); fit its CXP mixture where it has one; score it."""
    from model.data.cache import open_split
    from model.trajectory.bundle import load_bundle, rebundle
    from model.trajectory.fit_mixture import fit_bundle_mixture
    from model.trajectory.train import TrainOptions, train

    cfg, backbone = row_config(name, args)
    # batches narrowed to the row's neighbours and map segments (the compact radius; the tiny rows keep all)
    train_ds, val_ds = open_split(cache, "train", sample=cfg.sample), open_split(cache, "val", sample=cfg.sample)
    out = runs_dir(args) / name
    if source_row is None:
        # the budget is cumulative: a resumed row trains what its checkpoint lacks of the stop share of its slot
        done = checkpoint_history(out)
        prior_s = seconds_of(done)
        remaining_s = args.stop_share * per_row_s - prior_s
        schedule = None
        if args.lr_schedule == "cosine":  # its epochs fill the stop share; the whole slot is the guard against a
            schedule = cosine_epochs(cfg, train_ds, out, args, args.stop_share * per_row_s)  # probe too optimistic
            cfg = with_cosine(cfg, schedule["epochs"], args.lr_min)
            remaining_s = per_row_s - prior_s
        if (remaining_s <= 0 or len(done) >= cfg.train.epochs) and (out / "bundle").is_dir():
            bundle, history, new_s, sps = out / "bundle", done, 0.0, None
        else:
            t0 = time.perf_counter()
            result = train(cfg, train_ds, None, out, TrainOptions(seed=train_seed(args), resume=True, val_samples=0,
                                                                  progress=False, device="cpu",
                                                                  time_budget_s=max(remaining_s, 0.0),
                                                                  compile=args.compile))
            bundle, history, new_s, sps = result.bundle, result.history, time.perf_counter() - t0, result.samples_per_s
        trained = {"train_s": round(prior_s + new_s, 1), "train_s_resumed_from": round(prior_s, 1),
                   "epochs": len(history), "train_samples_per_s": None if sps is None else round(sps, 1),
                   "final_train_loss": history[-1] if history else {}, "cosine_schedule": schedule}
    else:
        cfg = shared_model_config(cfg, source_row, args)
        bundle = rebundle(runs_dir(args) / TRAINED_FROM[name] / "bundle", out / "bundle", cfg)
        trained = {k: source_row.get(k) for k in ("train_s", "epochs", "train_samples_per_s", "final_train_loss",
                                                  "cosine_schedule")}
        trained["model_of"] = TRAINED_FROM[name]
    fit: dict[str, Any] = {}
    if cfg.inference.method == "cxp":
        t1 = time.perf_counter()
        fit = fit_bundle_mixture(bundle, train_ds, seed=train_seed(args), max_samples=args.cxp_samples,
                                 max_iter=args.cxp_iter)
        fit = {"seconds": round(time.perf_counter() - t1, 1), "iterations": len(fit.get("loglik_history", []))}
    predictor = load_bundle(bundle, device="cpu")
    res = score(lambda batch, _alt: predictor.predict(batch), val_ds, idx, fig_index)
    return {"variant": name, "label": label, "backbone": backbone, "K": cfg.sampling.num_samples,
            "M": predictor.info["num_modes"], "inference": cfg.inference_label, **trained, "cxp_fit": fit, **res}


def reference_rows(val_ds, idx, fig_index) -> dict[str, dict[str, Any]]:
    from model.data.cache import ALT_REDRAWN
    from model.trajectory.baselines import ConstantVelocityPredictor
    from model.trajectory.known_truth import PerfectRoutePredictor, RedrawOraclePredictor

    cv, perfect = ConstantVelocityPredictor(), PerfectRoutePredictor()
    oracle, first = {}, val_ds.get_alternatives(np.asarray(idx[:1]))
    if ALT_REDRAWN in first:
        n = first[ALT_REDRAWN].shape[2]  # redraws per route
        oracle = {"redraw_oracle": {"label": f"Route + behaviour prior oracle ({n} redraws per route)", "M": f"{n}R",
                                    **score(RedrawOraclePredictor().predict_with, val_ds, idx, fig_index)}}
    return {
        "constant_velocity": {"label": "Constant velocity (floor)", "M": 1,
                              **score(lambda b, _a: cv.predict(b), val_ds, idx, fig_index)},
        "perfect_route_classifier": {"label": "Perfect route classifier (ceiling)", "M": "R",
                                     **score(perfect.predict_with, val_ds, idx, fig_index)},
        **oracle,
    }


# ------------------------------------------------------------------------------------------------ report


def lr_words(b: dict[str, Any]) -> str:
    if b.get("lr_schedule", "constant") == "constant":
        return "constant"
    if b.get("cosine_epochs"):
        return f"cosine to {b['lr_min']} over {b['cosine_epochs']} epochs per row (fixed; the slot is its time guard)"
    return (f"cosine to {b['lr_min']} over each row's epochs (as many as fit its share of the slot at the speed of a "
            f"probe run's second {PROBE_SAMPLES}-sample epoch; the whole slot is its time guard)")


def _fmt(v: Any, nd: int = 3) -> str:
    if not isinstance(v, (int, float)) or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


BOOTSTRAP_RESAMPLES = 2000


def paired_differences(ra: dict[str, Any], rb: dict[str, Any], resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = 0) -> dict[str, dict[str, Any]] | None:
    """Row A minus row B on recall, weight TV and true NLL with paired-bootstrap 95 % intervals over the same test
    samples (one shared set of resamples; recall is a ratio of sums, the others means); `better` is True / False when
    the interval excludes 0 in A's favour / against it, None when it contains 0; also the rollout recall where both
    were scored against redrawn rollouts. None without per-sample figures."""
    from benchmarks.table1_report import bootstrap_indices, interval

    pa, pb = ra.get("per_sample"), rb.get("per_sample")
    if not pa or not pb or len(pa["covered"]) != len(pb["covered"]):
        return None
    a = {k: np.asarray(v, float) for k, v in pa.items()}
    b = {k: np.asarray(v, float) for k, v in pb.items()}
    n = len(a["covered"])
    draws = bootstrap_indices(n, resamples, seed)

    def recall(c: dict[str, np.ndarray], idx: np.ndarray, key: str = "covered") -> np.ndarray:
        return c[key][idx].sum(-1) / np.maximum(c["eligible"][idx].sum(-1), 1.0)

    def recall_stats(key: str) -> tuple[float, list[float], float]:
        boot = recall(a, draws, key) - recall(b, draws, key)
        return (float(recall(a, np.arange(n), key) - recall(b, np.arange(n), key)),
                [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))], 1.0)

    tv, nll = a["weight_tv"] - b["weight_tv"], a["true_nll_3s"] - b["true_nll_3s"]
    stats = {  # metric: (difference, 95 % interval, +1 where higher is better)
        "route_recall": recall_stats("covered"),
        "weight_tv": (tv.mean(), interval(tv, draws), -1.0),
        "true_nll": (nll.mean(), interval(nll, draws), -1.0),
    }
    if "covered_rollouts" in a and "covered_rollouts" in b:  # both scored against redrawn rollouts
        stats["rollout_recall"] = recall_stats("covered_rollouts")
    out = {}
    for metric, (diff, (lo, hi), sign) in stats.items():
        better = True if sign * lo > 0 and sign * hi > 0 else False if sign * lo < 0 and sign * hi < 0 else None
        out[metric] = {"diff": float(diff), "ci95": [lo, hi], "better": better}
    return out


def load_run(name: str) -> dict[str, Any]:
    path = RESULTS_DIR / f"{name}.json"
    if not path.is_file():
        raise SystemExit(f"--compare: no stored run at {path}")
    return json.loads(path.read_text())


def compare_runs(results: dict[str, Any], other: dict[str, Any]) -> dict[str, Any]:
    """Every row of `results` minus the same row of `other` (another run on the same test samples: the same data
    and references), metric by metric with paired-bootstrap 95 % intervals. SystemExit when the test samples differ."""
    if results.get("test_count") != other.get("test_count") or results.get("data", {}).get("test_files") != \
            other.get("data", {}).get("test_files"):
        raise SystemExit("--compare: the two runs were scored on different test samples")
    return {"budget": {k: other.get("budget", {}).get(k) for k in ("lr", "lr_schedule", "training_wall_min_all_rows")},
            "rows": paired_rows(results["rows"], other.get("rows", {}))}


def paired_rows(rows: dict[str, Any], other_rows: dict[str, Any]) -> dict[str, Any]:
    """Each row minus the same row of `other_rows` (scored on the same samples), where both have it."""
    return {v: paired_differences(row, other_rows[v]) for v, row in rows.items() if v in other_rows}


def compare_validation(validation: dict[str, Any], other: dict[str, Any], key: str) -> dict[str, Any]:
    """Every validated row minus the same row of `other`'s validation on the same root `key` (paired intervals)."""
    theirs = other.get("validation", {}).get(key)
    if theirs is None:
        raise SystemExit(f"--compare: the other run has no validation on {key} (run it with --validate-on too)")
    return paired_rows(validation["rows"], theirs["rows"])


def rows_with(results: dict[str, Any], key: str) -> list[dict[str, Any]]:
    """The trained rows in Table I order, then the references, that carry `key` (rows scored before it existed
    lack it)."""
    from benchmarks.paper_figures import PAPER_TABLE1

    trained = [results["rows"][v] for v, _, _ in PAPER_TABLE1 if v in results["rows"]]
    return [r for r in [*trained, *results.get("references", {}).values()] if key in r]


def by_route_prob_lines(results: dict[str, Any]) -> list[str]:
    """Route recall per band of the true route probability (model.trajectory.known_truth.ROUTE_PROB_BANDS): which
    routes the modes miss, the likely or the unlikely ones."""
    rows = rows_with(results, "recall_by_route_prob")
    if not rows:
        return []
    bands = list(rows[0]["recall_by_route_prob"])
    counts = ", ".join(f"{b}: {rows[0]['recall_by_route_prob'][b]['routes']}" for b in bands)
    lines = ["", f"Route recall by the true route's probability (routes per band: {counts}):", "",
             "| Model | " + " | ".join(bands) + " |", "|---" * (len(bands) + 1) + "|"]
    for r in rows:
        lines.append("| " + " | ".join([r["label"], *(_fmt(r["recall_by_route_prob"][b]["route_recall"])
                                                        for b in bands)]) + " |")
    return lines


def miss_cause_lines(results: dict[str, Any]) -> list[str]:
    """The missed routes by cause (model.metrics.route_miss_causes): no mode on the route, or its own modes end too
    slow, too fast or beside it (rows scored before the split have none)."""
    from model.metrics import MISS_CAUSES

    rows = rows_with(results, "misses")
    if not rows:
        return []
    words = {"off_route": "no mode on the route", "behind": "on it, behind (too slow)",
             "ahead": "on it, ahead (too fast)", "lateral": "on it, beside"}
    lines = ["", "Missed routes by cause (share of the eligible routes; a mode belongs to the route nearest by ADE; "
             "an own mode's end error is split along and across the route's final direction):", "",
             "| Model | missed | " + " | ".join(words[c] for c in MISS_CAUSES) + " | mean along-track error of the "
             "too slow / too fast (m) |", "|---" * (len(MISS_CAUSES) + 3) + "|"]
    for r in rows:
        m = r["misses"]
        lines.append("| " + " | ".join([r["label"], _fmt(sum(m["share"].values())),
                                        *(f"{_fmt(m['share'][c])} ({m['count'][c]})" for c in MISS_CAUSES),
                                        _fmt(m["lengthwise_mean_along_m"])]) + " |")
    return lines


def comparison_lines(results: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    for other, vs in results.get("vs", {}).items():
        metrics = ["route_recall", "weight_tv", "true_nll"]
        if any(d and "rollout_recall" in d for d in vs["rows"].values()):
            metrics.append("rollout_recall")
        heads = {"route_recall": "route recall", "weight_tv": "weight TV", "true_nll": "true NLL 3s",
                 "rollout_recall": "rollout recall"}
        lines += ["", f"## Against the run `{other}` (same test samples; this run minus that one)", "",
                  "| Model | " + " | ".join(f"{heads[m]} [95 % CI]" for m in metrics) + " |",
                  "|---" * (len(metrics) + 1) + "|"]
        for variant, diffs in vs["rows"].items():
            if diffs is None or variant not in results["rows"]:
                continue
            cells = ["-" if (d := diffs.get(m)) is None else f"{d['diff']:+.3f} [{d['ci95'][0]:+.3f}, "
                     f"{d['ci95'][1]:+.3f}]" + ("" if d["better"] is None else " better" if d["better"] else " worse")
                     for m in metrics]
            lines.append("| " + " | ".join([results["rows"][variant]["label"], *cells]) + " |")
    return lines


def claims(rows: dict[str, dict]) -> list[str]:
    """The paper's claims, checked on the known truth (higher recall, lower TV and NLL are better); with per-sample
    figures each metric's difference carries a paired-bootstrap 95 % interval and only a resolved one counts."""
    def cmp(a: str, b: str, what: str) -> str | None:
        if a not in rows or b not in rows:
            return None
        ra, rb = rows[a], rows[b]
        paired = paired_differences(ra, rb)
        if paired is not None:
            paired = {m: paired[m] for m in ("route_recall", "weight_tv", "true_nll")}
            better = sum(d["better"] is True for d in paired.values())
            worse = sum(d["better"] is False for d in paired.values())
            verdict = ("holds" if better == 3 else "does not hold (the opposite holds)" if worse == 3 else
                       f"better on {better} of 3 metrics, worse on {worse}, not resolved on {3 - better - worse}")
            names = {"route_recall": "recall", "weight_tv": "TV", "true_nll": "true NLL"}
            parts = [f"{names[m]} {_fmt(ra[m])} vs {_fmt(rb[m])} (difference {d['diff']:+.3f} "
                     f"[{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}])" for m, d in paired.items()]
            return f"- {what}: {verdict} ({ra['label']} vs {rb['label']}: " + ", ".join(parts) + ")."
        better = {"route_recall": ra["route_recall"] > rb["route_recall"],
                  "weight_tv": ra["weight_tv"] < rb["weight_tv"], "true_nll": ra["true_nll"] < rb["true_nll"]}
        wins = sum(better.values())
        verdict = "holds" if wins == 3 else "does not hold" if wins == 0 else f"holds on {wins} of 3 metrics"
        return (f"- {what}: {verdict} ({ra['label']} vs {rb['label']}: recall {_fmt(ra['route_recall'])} vs "
                f"{_fmt(rb['route_recall'])}, TV {_fmt(ra['weight_tv'])} vs {_fmt(rb['weight_tv'])}, "
                f"true NLL {_fmt(ra['true_nll'])} vs {_fmt(rb['true_nll'])}).")

    pairs = [("cuae_k6", "cvae_k6", "CUAE beats CVAE at K=M=6"),
             ("cuae_k65", "cvae_k65", "CUAE beats CVAE at K=M=65"),
             ("cuae_clusters", "cuae_k6", "Clusters (K=65 -> M=6) beat raw K=M=6 samples (CUAE)"),
             ("cvae_clusters", "cvae_k6", "Clusters (K=65 -> M=6) beat raw K=M=6 samples (CVAE)"),
             ("cxp_cuae_clusters", "cuae_clusters", "CXP improves on prior sampling (CUAE+clusters)"),
             ("cxp_cvae_clusters", "cvae_clusters", "CXP improves on prior sampling (CVAE+clusters)"),
             ("gmm_cuae", "cuae_clusters", "A GMM latent beats clusters of a Gaussian latent (CUAE)"),
             ("gmm_cuae", "gmm_cvae", "GMM-CUAE beats GMM-CVAE")]
    lines = [line for a, b, what in pairs if (line := cmp(a, b, what)) is not None]
    return lines or ["None checked: this run has no pair of the claims' rows (" + ", ".join(sorted(rows)) + ")."]


def markdown(results: dict[str, Any], figure_file: str = "known_truth.png") -> str:
    from benchmarks.paper_figures import PAPER_TABLE1

    b, d = results["budget"], results.get("data", {})
    counts = d.get("cache_counts", {}).get("by_split", {})
    lines = [
        "# Known truth: Table I on simulated junctions with stated route probabilities",
        "",
        f"Data: {b['minutes_per_scenario']} simulated minutes per scenario ({', '.join(b.get('scenarios', []))}; seed "
        f"{b['seed']}), the last {b.get('recording_s', 60.0):.0f} s recording of each forked into its true "
        f"alternatives (one rollout per open "
        f"route at every t0 with frame_id % {b['alternatives_stride']} == 0). Cache stride {b['cache_stride']}: "
        f"{counts.get('train', '?')} training samples, {results.get('test_count', '?')} scored test samples "
        f"({results.get('multimodal_count', '?')} multimodal: two or more alternatives more than 2 m apart at 3 s)."
        + (f" Data root made by: {d['simulate']['command']}." if "command" in d.get("simulate", {}) else "")
        + "".join(f" Training split also holds the {e['recordings']} training recordings of root {e['root']} (seed "
                  f"{e['seed']}, {e['minutes']} simulated minutes per scenario; --extra-train)."
                  for e in d.get("simulate", {}).get("extra_train", [])),
        "",
        f"Budget ({b['mode']}): {b['training_wall_min_all_rows']} min of training wall time for all rows together "
        f"({b['training_wall_s_per_row']} s per trained model: a model stops after the epoch that crosses "
        f"{b.get('stop_after_epoch_crossing_share', 1.0):.0%} of it), {b['process']}"
        + (f"; the CXP rows reuse the trained model of their +clusters row ({len(b['shared_models'])} rows, "
           f"{b['trained_models']} trained models)" if b.get("shared_models") else "")
        + "; epochs " + ("of" if "epochs" in b else "over a fixed seeded subset of")
        + f" {b['train_samples_per_epoch']} training samples"
        + (" drawn without repeats from the whole training split" if "epochs" in b else "")
        + f", batch {b['batch_size']}, Adam lr {b['lr']} " + lr_words(b)
        + f"; CXP EM <= {b['cxp_em_iter']} iterations on "
        f"{b['cxp_fit_samples']} training samples"
        + (f"; training seed {b['train_seed']} (a replicate: the data's seed is {b['seed']})" if "train_seed" in b
           else "") + ". Backbone: "
        f"{sorted({r.get('backbone', '?') for r in results['rows'].values()})}. "
        + (f"Summed row wall time {results['wall_s'] / 60:.1f} min" if "wall_s" in results
           else "Summed row wall time not recorded (the run was rescored before rows kept their training time)")
        + (f"; the run (simulation, cache, references and every row) took {results['run_wall_s'] / 60:.1f} min of "
           "wall time" if results.get("run_wall_s") else "")
        + (f"; rescored afterwards in {results['rescore_wall_s'] / 60:.1f} min (not part of the budget)"
           if results.get("rescore_wall_s") else "")
        + "".join(f"; extended from a run of {e['budget_min']} min (`--extend`: every model trained on from its "
                  "checkpoint to this budget, cumulative; the run wall time sums both)"
                  for e in results.get("extended_from", [])) + ".",
        "",
        "Metrics (model.metrics, model.trajectory.known_truth): route recall = share of true alternatives with "
        "p >= 0.1 that a mode reaches within 2 m FDE; weight TV = total variation between the true route "
        "probabilities and the mode weights summed per route (a mode belongs to the nearest alternative by ADE); "
        "true NLL = sum_r p_r x mixture NLL of y_r at 3 s; minADE/minFDE against the observed future (m). "
        "Alternatives ending within 2 m of each other are merged first.",
        "",
        "| Model | K | M | train s | epochs | route recall | weight TV | true NLL 3s | minADE | minFDE | "
        "multimodal recall | multimodal TV | multimodal NLL 3s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def line(r: dict, k: Any, m: Any, train_s: Any, epochs: Any) -> str:
        mm = r.get("multimodal", {})
        return "| " + " | ".join([r["label"], str(k), str(m), _fmt(train_s, 0), str(epochs),
                                  _fmt(r["route_recall"]), _fmt(r["weight_tv"]), _fmt(r["true_nll"]),
                                  _fmt(r["minADE"]), _fmt(r["minFDE"]), _fmt(mm.get("route_recall")),
                                  _fmt(mm.get("weight_tv")), _fmt(mm.get("true_nll"))]) + " |"

    for v, _, _ in PAPER_TABLE1:
        if v in results["rows"]:
            r = results["rows"][v]
            lines.append(line(r, r["K"], r["M"], r["train_s"], r["epochs"]))
    for r in results.get("references", {}).values():
        lines.append(line(r, "-", r["M"], None, "-"))
    rows = results["rows"]
    if rows:
        best = max(rows.values(), key=lambda r: (r["route_recall"], -r["weight_tv"]))
        lines += ["", f"Targets: best row {best['label']}: route recall {_fmt(best['route_recall'])} (target >= 0.95"
                  f", {'met' if best['route_recall'] >= 0.95 else 'not met'}), weight TV {_fmt(best['weight_tv'])} "
                  f"(target <= 0.10, {'met' if best['weight_tv'] <= 0.10 else 'not met'})."
                  " The overall TV averages over "
                  "every test sample, most of which have a single distinct future over the horizon (TV 0 whenever "
                  "all weight sits on it); the multimodal columns are the informative ones."]
    lines += by_route_prob_lines(results) + miss_cause_lines(results)
    lines += rollout_lines(results)
    lines += ["", "## The paper's claims on the known truth", "", *claims(rows), *comparison_lines(results),
              *validation_lines(results), "", f"![true alternatives and predicted modes]({figure_file})"]
    return "\n".join(lines) + "\n"


def rollout_lines(results: dict[str, Any]) -> list[str]:
    """Markdown: the rows against the redrawn rollouts (--redraws: each route rolled out N times with the car's
    hidden behaviour drawn again), where the run has them."""
    rows = rows_with(results, "rollout_recall")
    if not rows:
        return []
    n = results.get("data", {}).get("simulate", {}).get("redraws", "N")
    lines = ["", f"## Against the hidden behaviour ({n} redrawn rollouts per route)", "",
             "No recording shows a car's IDM target speed and exponent (drawn at spawn), so the one rollout per "
             f"route above is one draw of its future. Each route is also rolled out {n} times with both drawn again "
             "(model.data.simulate.redraw_hidden): rollout recall = each eligible route counts the share of its "
             "rollouts that a mode reaches within 2 m FDE; rollout NLL = sum_r p_r / N x mixture NLL of each "
             "rollout at 3 s. The perfect route classifier (one rollout per route as its modes) shows what knowing "
             "the route without the hidden behaviour is worth."
             + (f" The route + behaviour prior oracle takes the {n} redrawn rollouts of every route as its modes "
                "(weights p_r / N): its route recall against the recorded rollout is what knowing the route and the "
                "spawn distribution of the hidden behaviour, but not its value, reaches with that many modes per "
                "route (its rollout recall is 1 by construction)." if "redraw_oracle" in results.get("references", {})
                else ""), "",
             "| Model | route recall (one rollout) | rollout recall | true NLL 3s (one rollout) | rollout NLL 3s | "
             "multimodal rollout recall |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append("| " + " | ".join([r["label"], _fmt(r["route_recall"]), _fmt(r["rollout_recall"]),
                                        _fmt(r["true_nll"]), _fmt(r["true_nll_rollouts"]),
                                        _fmt(r.get("multimodal", {}).get("rollout_recall"))]) + " |")
    return lines


def validation_lines(results: dict[str, Any]) -> list[str]:
    """Markdown: the rows scored on other simulations' forked recordings (--validate-on), with their pairings."""
    lines: list[str] = []
    for key, val in results.get("validation", {}).items():
        rollouts = any("rollout_recall" in r for r in val["rows"].values())
        lines += ["", f"## Validation on `{key}` (another simulation's forked recordings; never the test samples)", "",
                  "| Model | samples | route recall | weight TV | true NLL 3s | multimodal recall (samples) | "
                  "recall by route probability |" + (" rollout recall | rollout NLL 3s |" if rollouts else ""),
                  "|---|---|---|---|---|---|---|" + ("---|---|" if rollouts else "")]
        for v, r in val["rows"].items():
            label = results["rows"].get(v, {}).get("label", v)
            mm = r.get("multimodal", {})
            bands = " / ".join(f"{b} {_fmt(x['route_recall'])}" for b, x in r.get("recall_by_route_prob", {}).items())
            lines.append(f"| {label} | {r['count']} | {_fmt(r['route_recall'])} | {_fmt(r['weight_tv'])} | "
                         f"{_fmt(r['true_nll'])} | {_fmt(mm.get('route_recall'))} ({mm.get('count', '-')}) | "
                         f"{bands or '-'} |" + (f" {_fmt(r.get('rollout_recall'))} | "
                                                 f"{_fmt(r.get('true_nll_rollouts'))} |" if rollouts else ""))
        for other, diffs in val.get("vs", {}).items():
            for v, d in diffs.items():
                if d:
                    parts = [f"{name} {x['diff']:+.3f} [{x['ci95'][0]:+.3f}, {x['ci95'][1]:+.3f}]"
                             for name, x in (("route recall", d["route_recall"]),
                                             ("rollout recall", d.get("rollout_recall"))) if x]
                    lines.append(f"\nAgainst `{other}` on the same validation samples, {v}: {', '.join(parts)}.")
    return lines


def figure(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from benchmarks.paper_figures import PAPER_TABLE1

    fig_info = results["figure"]
    panels = [("True alternatives", {"xy": fig_info["alt_xy"], "prob": fig_info["alt_prob"]})]
    panels += [(results["rows"][v]["label"], results["rows"][v]["figure_modes"]) for v, _, _ in PAPER_TABLE1
               if v in results["rows"]]
    panels += [(r["label"], r["figure_modes"]) for k, r in results.get("references", {}).items()
               if k == "constant_velocity"]
    cols = 4
    rows_n = int(math.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.2 * cols, 3.0 * rows_n), squeeze=False)
    truth = np.asarray(fig_info["alt_xy"])
    span = np.concatenate([truth.reshape(-1, 2), np.asarray(fig_info["history_xy"])])
    lo, hi = span.min(0) - 4.0, span.max(0) + 4.0
    for ax, (title, modes) in zip(axes.flat, panels, strict=False):
        ax.plot(*np.asarray(fig_info["history_xy"]).T, color="k", lw=1.5)
        for y in truth:
            ax.plot(*y.T, color="0.8", lw=3, zorder=0)
        for xy, p in zip(modes["xy"], modes["prob"], strict=True):
            xy = np.asarray(xy)
            ax.plot(*xy.T, lw=1.2)
            ax.annotate(f"{p:.2f}", xy[-1], fontsize=7)
        ax.set_title(title, fontsize=8)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"{FIGURE_SCENARIO} test sample {fig_info['index']} (agent frame, m): true alternatives (grey) "
                 "with p, each row's modes with weights", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_info(ds, k: int) -> dict[str, Any]:
    from model.trajectory.known_truth import alternatives_tensors

    alt = alternatives_tensors(ds.get_alternatives(np.asarray([k])))
    valid = alt["alt_valid"][0].numpy()
    batch = ds.get_batch(np.asarray([k]))
    routes = ds.get_alternatives(np.asarray([k]))["alt_route"][0]
    return {"index": int(k), "track_id": batch.meta["track_id"][0], "frame_id": int(batch.meta["frame_id"][0]),
            "alt_xy": np.round(alt["alt_xy"][0].numpy()[valid], 2).tolist(),
            "alt_prob": np.round(alt["alt_prob"][0].numpy()[valid], 4).tolist(),
            "alt_route": [str(r) for r in routes[valid]],
            "history_xy": np.round(batch.hist_xy[0].double().numpy(), 2).tolist()}


def store(path: Path, results: dict[str, Any]) -> None:
    """Write atomically: other workers read it without the lock."""
    write_atomic(path, json.dumps(results, indent=2, sort_keys=True, default=float) + "\n")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    from benchmarks.paper_figures import PAPER_TABLE1
    from model.data.cache import open_split

    t_run = time.perf_counter()

    names = [v for v, _, _ in PAPER_TABLE1 if not args.rows or v in args.rows]
    if args.quick:
        names = args.rows or ["cvae_k6", "cuae_clusters"]
        args.root = str(Path(args.root).with_name(Path(args.root).name + "_quick"))
    missing = sorted({TRAINED_FROM[v] for v in names if v in TRAINED_FROM} - set(names))
    if missing:
        raise SystemExit(f"--rows: the CXP rows reuse the models of {missing}; add them")
    budget = budget_of(args, names)
    if args.data_only:
        Path(args.root).mkdir(parents=True, exist_ok=True)
        _, data_info = ensure_data(Path(args.root), args)
        print(json.dumps({"root": args.root, "cache_counts": data_info["cache_counts"]}), flush=True)
        return 0
    name = args.name or ("known_truth_quick" if args.quick else "known_truth")
    path = RESULTS_DIR / f"{name}.json"
    if args.report_only and path.exists():
        results: dict[str, Any] = json.loads(path.read_text())
    elif (args.extend or args.rescore) and not args.worker:
        if not path.exists():
            raise SystemExit(f"--extend / --rescore: no stored run at {path}; run without them first")
        stored = json.loads(path.read_text())
        results = extend_results(stored, budget) if args.extend else rescore_results(stored, budget)
    else:
        results = resume_results(path, budget, discard=args.fresh and not args.worker)
    if args.validate_on:
        key = Path(args.validate_on).name
        results.setdefault("validation", {})[key] = validation = validate(names, args)
        if args.compare:  # the same rows of another run, scored on the same validation samples
            validation["vs"] = {args.compare: compare_validation(validation, load_run(args.compare), key)}
        store(path, results)
        print(json.dumps({"validation": {r: v["route_recall"] for r, v in validation["rows"].items()},
                          **({"vs": validation["vs"]} if "vs" in validation else {})}))
        return 0
    if args.report_only:
        if args.compare:
            results.setdefault("vs", {})[args.compare] = compare_runs(results, load_run(args.compare))
            store(path, results)
        (RESULTS_DIR / f"{name}.md").write_text(markdown(results, f"{name}.png"))
        figure(results, RESULTS_DIR / f"{name}.png")
        print(json.dumps({"rows": sorted(results["rows"])}), flush=True)
        return 0
    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    if args.worker:
        cache = root / "cache"
    else:
        cache, data_info = ensure_data(root, args)
        results["environment"], results["data"] = environment(), data_info
    val_ds = open_split(cache, "val")
    idx = val_ds.alternatives_indices()
    if args.eval_samples and args.eval_samples < len(idx):
        idx = np.sort(np.random.default_rng(args.seed).choice(idx, size=args.eval_samples, replace=False))
    fig_index = figure_sample(val_ds, idx)
    if not args.worker:
        results["figure"] = figure_info(val_ds, fig_index)
        RESULTS_DIR.mkdir(parents=True, exist_ok=True)
        if "references" not in results:
            results["references"] = reference_rows(val_ds, idx, fig_index)
            results["test_count"] = results["references"]["perfect_route_classifier"]["count"]
            results["multimodal_count"] = results["references"]["perfect_route_classifier"]["multimodal"]["count"]
        store(path, results)
    children = [spawn_worker(argv) for _ in range(args.workers - 1)] if not args.worker else []
    try:
        work_rows(names, args, cache, idx, fig_index, path, name)
        for child in children:
            if child.wait() != 0:
                raise SystemExit(f"[known_truth] a worker exited with {child.returncode}")
    finally:  # a part that fails counts its wall time too (summed over resumes)
        if not args.worker:
            add_wall_time(path, root, "rescore_wall_s" if args.rescore else "run_wall_s", time.perf_counter() - t_run)
    if args.worker:
        return 0
    results = json.loads(path.read_text())
    (RESULTS_DIR / f"{name}.md").write_text(markdown(results, f"{name}.png"))
    figure(results, RESULTS_DIR / f"{name}.png")
    write_result(name, results)
    return 0


def simulated_seed(root: Path) -> int | None:
    """The --seed a known-truth root was simulated with (its data/simulate.json), None without one."""
    meta = root / "data" / "simulate.json"
    return json.loads(meta.read_text()).get("seed") if meta.is_file() else None


def validate(names: list[str], args: argparse.Namespace) -> dict[str, Any]:
    """Every trained row of the stored run (its bundle under --root) scored on the forked test recordings of the
    known-truth root --validate-on (a simulation with another seed), with per-sample figures for paired comparisons."""
    from model.data.cache import open_split
    from model.trajectory.bundle import load_bundle
    from model.trajectory.known_truth import evaluate_known_truth

    cache = Path(args.validate_on) / "cache"
    if not (cache / "manifest.json").is_file():
        raise SystemExit(f"--validate-on: no known-truth cache at {cache} (make one with --data-only --root "
                         f"{args.validate_on} --seed S, S other than the run's --seed)")
    seed = simulated_seed(Path(args.validate_on))
    if seed == args.seed:
        raise SystemExit(f"--validate-on: {args.validate_on} was simulated with the run's own --seed {args.seed}: "
                         "its recordings would be the test data, not a validation set")
    extra = extra_training_seeds(Path(args.root) / "data" / "simulate.json")
    if seed in extra:
        raise SystemExit(f"--validate-on: {args.validate_on} was simulated with seed {seed}, whose recordings were "
                         f"added to this run's training split (--extra-train {extra[seed]}): not a validation set")
    out: dict[str, Any] = {"root": str(args.validate_on), "rows": {}}
    for name in names:
        bundle = runs_dir(args) / name / "bundle"
        if not bundle.is_dir():
            continue
        predictor = load_bundle(bundle, device="cpu")
        ds = open_split(cache, "val", sample=predictor.sample_config)
        res = evaluate_known_truth(lambda batch, _alt, p=predictor: p.predict(batch), ds, ds.alternatives_indices())
        out["rows"][name] = res
        print(f"[known_truth] validation {name}: recall {res['route_recall']:.3f} ({res['count']} samples)",
              flush=True)
    return out


def add_wall_time(path: Path, root: Path, key: str, seconds: float) -> None:
    """Add `seconds` to the stored run's `key` (run_wall_s; a rescore's own rescore_wall_s is not part of the run's
    budget), under the results lock."""
    with locked(root / "results.lock"):
        results = json.loads(path.read_text())
        results[key] = results.get(key, 0.0) + seconds
        store(path, results)


def spawn_worker(argv: list[str] | None):
    """Another process over the same rows (it takes the rows nobody holds; the data and references exist)."""
    import subprocess
    import sys

    args = [a for a in (sys.argv[1:] if argv is None else argv) if a not in ("--fresh", "--extend", "--rescore")]
    return subprocess.Popen([sys.executable, "-m", "benchmarks.known_truth", *args, "--worker"])


def work_rows(names: list[str], args, cache: Path, idx, fig_index, path: Path, name: str) -> None:
    """Score every row this process can take: the trained rows first, each CXP row once its +clusters row is
    stored; rows held by another live process (a claim file) are left to it, and a row whose process died is taken
    over. Results are merged under a lock."""
    order = [v for v in names if v not in TRAINED_FROM] + [v for v in names if v in TRAINED_FROM]
    for variant in order:
        source = TRAINED_FROM.get(variant)
        stored = stored_rows(path)
        while source is not None and source not in stored:
            if claim(runs_dir(args) / source / "claim"):  # its process is gone: train it here
                do_row(source, names, args, cache, idx, fig_index, path, name)
            else:
                time.sleep(5.0)  # still training in another process
            stored = stored_rows(path)
        if variant in stored or not claim(runs_dir(args) / variant / "claim"):
            continue
        do_row(variant, names, args, cache, idx, fig_index, path, name, source_row=stored.get(source))


def stored_rows(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())["rows"]


def do_row(variant: str, names: list[str], args, cache: Path, idx, fig_index, path: Path, name: str,
           source_row: dict[str, Any] | None = None) -> None:
    """Train (or, for a CXP row, reuse `source_row`'s model), score and store one row."""
    from benchmarks.paper_figures import PAPER_TABLE1

    labels = {v: label for v, label, _ in PAPER_TABLE1}
    t0 = time.perf_counter()
    row = run_row(variant, labels[variant], args, cache, idx, fig_index, per_model_s(args, names),
                  source_row=source_row)
    elapsed = round(time.perf_counter() - t0, 1)
    with locked(Path(args.root) / "results.lock"):
        results = json.loads(path.read_text())
        kept = results.get("trained_row_wall_s", {}).get(variant)  # a rescored row: its training run's time
        row["row_wall_s"] = elapsed if kept is None else kept
        if kept is not None:
            row["rescore_s"] = elapsed
        results["rows"][variant] = row
        results["wall_s"] = sum(r.get("row_wall_s", 0.0) for r in results["rows"].values())
        store(path, results)
        (RESULTS_DIR / f"{name}.md").write_text(markdown(results, f"{name}.png"))
    print(f"[known_truth] {labels[variant]}: recall {row['route_recall']:.3f} TV {row['weight_tv']:.3f} "
          f"true NLL {row['true_nll']:.2f} ({row['train_s']:.0f} s train, {row['epochs']} epochs)", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
