"""Table I to convergence on this CPU: the `_compact` backbone of every row, trained, fitted and evaluated.

    python -m benchmarks.table1_compact [--stage train|eval|all] [--cache C] [--runs R] [--quick]

Stage `train` (resumable, several processes may share it: each takes the next unclaimed job) trains the jobs in
`JOBS` order: one model per trained row (the CXP rows reuse the weights of their +clusters row, as the paper: CXP
is an inference method over a trained model), then extra seeds for the rows of the paper's findings. Every job
trains `<row>_compact` (model/trajectory/config.py) in rounds of `round_samples` training samples with the plateau
schedule (halve the lr when the minADE on the selection set improves by less than 1 %, stop at the third time)
or until its budget of ROUNDS rounds, whichever comes first, and writes its log.csv, TensorBoard events and
checkpoints under --runs (weights trained on licensed data: outside the repository).

Model selection never sees the reported split: the selection set is 6 seeded *training* recordings held out of
training (whole files, as the validation split); the table is scored on every sample of the cache's held-out
validation recordings. Stage `eval` is in benchmarks/table1_report.py's terms: see there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from benchmarks.common import claim, locked, write_atomic

DEFAULT_CACHE = "/work/cache/interaction_s10"
DEFAULT_RUNS = "/work/runs/table1_compact"
SELECTION_FILES = 6
SELECTION_SAMPLES = 1500

# (trained row, seed), most important first: the K=6 pair, the clusters rows (and through them CXP), K=65, GMM;
# then the extra seeds of the K=6 finding, then those of the clusters rows (and through them CXP).
JOBS: tuple[tuple[str, int], ...] = (
    ("cuae_k6", 0), ("cvae_k6", 0), ("cuae_clusters", 0), ("cvae_clusters", 0), ("cuae_k65", 0), ("cvae_k65", 0),
    ("gmm_cuae", 0), ("gmm_cvae", 0),
    ("cuae_k6", 1), ("cvae_k6", 1), ("cuae_k6", 2), ("cvae_k6", 2),
    ("cuae_clusters", 1), ("cvae_clusters", 1), ("cuae_clusters", 2), ("cvae_clusters", 2),
)
# The budget of a job in rounds of --round-samples training samples, the same for both rows of each comparison of
# the paper's findings (CVAE vs CUAE of one family); the rows that decode 65 or 390 latents per sample get fewer.
ROUNDS: dict[str, int] = {"cvae_k6": 5, "cuae_k6": 5, "cvae_clusters": 4, "cuae_clusters": 4, "cvae_k65": 4,
                          "cuae_k65": 4, "gmm_cvae": 3, "gmm_cuae": 3}


class IndexedView:
    """A dataset restricted to `indices` (in that order): len, get_batch and the per-sample file names."""

    def __init__(self, ds: Any, indices: np.ndarray) -> None:
        self.ds, self.indices = ds, np.asarray(indices, dtype=np.int64)
        self.files = ds.files[self.indices]
        self.scenarios = ds.scenarios[self.indices]

    def __len__(self) -> int:
        return len(self.indices)

    def get_batch(self, indices: np.ndarray):
        return self.ds.get_batch(self.indices[np.asarray(indices, dtype=np.int64)])


def selection_split(files: np.ndarray, n_files: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the training recordings and of `n_files` seeded held-out training recordings."""
    names = np.unique(files)
    held = set(np.random.default_rng(seed).choice(names, size=min(n_files, len(names) - 1), replace=False))
    is_held = np.asarray([f in held for f in files])
    return np.flatnonzero(~is_held), np.flatnonzero(is_held)


def open_data(cache: str, sample_cfg, seed: int = 0) -> tuple[IndexedView, IndexedView]:
    """(training view, selection view): the selection view is a seeded shuffle, so its first n are a random subset."""
    from model.data.cache import open_split

    ds = open_split(cache, "train", sample=sample_cfg)
    train_idx, sel_idx = selection_split(ds.files, SELECTION_FILES, seed)
    sel_idx = sel_idx[np.random.default_rng(seed).permutation(len(sel_idx))]
    return IndexedView(ds, train_idx), IndexedView(ds, sel_idx)


def job_rounds(runs: Path, row: str) -> int:
    """The round budget of `row`: ROUNDS, or the value in RUNS/rounds.json (read at the start of every job, so a
    running table can be re-budgeted; the value used is recorded in the job's done.json)."""
    override = runs / "rounds.json"
    if override.exists():
        return int(json.loads(override.read_text()).get(row, ROUNDS[row]))
    return ROUNDS[row]


def job_dir(runs: Path, row: str, seed: int) -> Path:
    return runs / f"{row}_compact_s{seed}"


def train_job(row: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    from model.trajectory.config import get_variant
    from model.trajectory.train import TrainOptions, train

    cfg = get_variant(f"{row}_compact")
    rounds = max(1, round(job_rounds(Path(args.runs), row) * args.rounds_scale))
    cfg = cfg.replace(train=dataclasses.replace(cfg.train, epochs=rounds,
                                                round_samples=args.round_samples or cfg.train.round_samples,
                                                plateau_patience=args.patience or cfg.train.plateau_patience,
                                                **schedule_overrides(args)))
    source = warm_source(args, row, seed)
    train_ds, sel_ds = open_data(args.cache, cfg.sample)
    out = job_dir(Path(args.runs), row, seed)
    done = out / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    spent = json.loads((out / "spent.json").read_text())["train_s"] if (out / "spent.json").exists() else 0.0
    t0 = time.perf_counter()
    try:
        result = train(cfg, train_ds, sel_ds, out, TrainOptions(
            device="cpu", seed=seed, resume=True, val_samples=args.selection_samples, progress=False,
            time_budget_s=max(args.job_cap_s - spent, 1.0) if args.job_cap_s else None,
            init_from=str(source) if source else None, compile=args.compile))
    finally:  # an interrupted job (Ctrl-C, SIGTERM) resumes from its last round with its time so far counted
        spent += time.perf_counter() - t0
        (out / "spent.json").write_text(json.dumps({"train_s": spent}))
    hist = result.history
    stopped_by = "plateau rule" if hist and hist[-1].get("stop") else (
        "round budget" if len(hist) >= cfg.train.epochs else "time cap")
    summary = {"row": row, "seed": seed, "config": cfg.name, "rounds": len(hist), "round_budget": rounds,
               "train_s": spent,
               "train_samples_seen": len(hist) * cfg.train.round_samples, "samples_per_s": result.samples_per_s,
               "stopped_by": stopped_by, "plateau_patience": cfg.train.plateau_patience,
               "selection_minADE": [h["val_minADE"] for h in hist],
               "best_bundle": str(result.best_bundle), "schedule": cfg.train.schedule,
               "torch_threads": args.threads, "compiled": bool(args.compile)}
    if source:
        summary["warm_start"] = warm_start_info(source)
    if stopped_by != "time cap" or (args.job_cap_s and spent >= args.job_cap_s):
        done.write_text(json.dumps(summary, indent=2))
    return summary


def schedule_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """--schedule / --lr / --lr-min / --precision, where given: the TrainConfig fields they replace."""
    out: dict[str, Any] = {}
    if getattr(args, "precision", "float32") != "float32":
        out["precision"] = args.precision
    if args.schedule:
        out["schedule"] = args.schedule
    if args.lr:
        out["lr"] = args.lr
    if args.lr_min is not None:
        out["lr_min"] = args.lr_min
    return out


def warm_source(args: argparse.Namespace, row: str, seed: int) -> Path | None:
    """The checkpoint a job starts from under --warm-start RUNS: the same job's selected (best) round there."""
    if not args.warm_start:
        return None
    src = job_dir(Path(args.warm_start), row, seed) / "checkpoints" / "best"
    if not (src / "manifest.json").exists():
        raise SystemExit(f"--warm-start {args.warm_start}: {src} has no checkpoint to start {row} seed {seed} from")
    return src


def warm_start_info(source: Path) -> dict[str, Any]:
    """Where a warm-started job began: the source job's rounds, samples seen and training time (its done.json)."""
    done = source.parent.parent / "done.json"
    info = json.loads(done.read_text()) if done.exists() else {}
    return {"from": str(source), "rounds": info.get("rounds"), "train_samples_seen": info.get("train_samples_seen"),
            "train_s": info.get("train_s"), "selection_minADE_best": min(info.get("selection_minADE") or [math.nan])}


def selected_jobs(args: argparse.Namespace) -> tuple[tuple[str, int], ...]:
    """`--jobs ROW:SEED ...` when given (a long-budget table of a few rows), else JOBS (its first --max-jobs)."""
    if args.jobs:
        out = []
        for spec in args.jobs:
            row, _, seed = spec.partition(":")
            if row not in ROUNDS or not seed.isdigit():
                raise SystemExit(f"--jobs {spec!r}: expected ROW:SEED with ROW one of {sorted(ROUNDS)}")
            out.append((row, int(seed)))
        return tuple(out)
    return JOBS[: args.max_jobs] if args.max_jobs else JOBS


def schedule_record(args: argparse.Namespace) -> dict[str, Any]:
    """What --schedule / --lr / --lr-min / --precision / --warm-start changed, for RUNS/schedule.json (read by the
    report)."""
    rec: dict[str, Any] = dict(schedule_overrides(args))
    if args.warm_start:
        rec["warm_start"] = str(args.warm_start)
    return rec


def stored_schedule(runs: Path) -> dict[str, Any]:
    """RUNS/schedule.json (what --schedule / --lr / --lr-min / --warm-start changed), or {} for the configs' own."""
    path = runs / "schedule.json"
    return json.loads(path.read_text()) if path.exists() else {}


def stage_train(args: argparse.Namespace) -> list[dict[str, Any]]:
    runs = Path(args.runs)
    record = schedule_record(args)
    if record:
        runs.mkdir(parents=True, exist_ok=True)
        with locked(runs / "schedule.lock"):  # several train processes start at once on one RUNS
            stored = stored_schedule(runs)
            if stored and stored != record:
                raise SystemExit(f"{runs / 'schedule.json'}: these runs were trained with {stored}, not {record}")
            write_atomic(runs / "schedule.json", json.dumps(record, sort_keys=True))
    summaries = []
    jobs = selected_jobs(args)
    for row, seed in jobs:
        out = job_dir(runs, row, seed)
        if (out / "done.json").exists():
            summaries.append(json.loads((out / "done.json").read_text()))
            continue
        if not claim(out / "claim"):
            print(f"[table1_compact] {row} seed {seed}: taken by another process", flush=True)
            continue
        t0 = time.perf_counter()
        s = train_job(row, seed, args)
        print(f"[table1_compact] {row} seed {seed}: {s['rounds']} rounds, {s['train_s']:.0f} s, "
              f"{s['samples_per_s']:.0f} samples/s, stopped by {s['stopped_by']}, selection minADE "
              f"{s['selection_minADE'][-1] if s['selection_minADE'] else float('nan'):.3f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        summaries.append(s)
    return summaries


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stage", choices=("train", "eval", "all"), default="all")
    p.add_argument("--cache", default=DEFAULT_CACHE)
    p.add_argument("--runs", default=DEFAULT_RUNS, help="run directories (outside the repo)")
    p.add_argument("--job-cap-s", type=float, default=0.0, help="wall-clock training cap per job (0: none)")
    p.add_argument("--rounds-scale", type=float, default=1.0, help="multiply every job's ROUNDS budget")
    p.add_argument("--round-samples", type=int, default=20_000, help="training samples per round (0: config's)")
    p.add_argument("--selection-samples", type=int, default=SELECTION_SAMPLES)
    p.add_argument("--max-jobs", type=int, default=0, help="only the first N jobs of JOBS (0: all)")
    p.add_argument("--patience", type=int, default=0,
                   help="stop at this many stale rounds (< 1 %% better than the best before; 0: the config's 3)")
    p.add_argument("--jobs", nargs="*", default=[], help="train only these ROW:SEED jobs, in this order")
    p.add_argument("--schedule", choices=("plateau", "cosine"), default="",
                   help="replace the config's lr schedule (cosine: lr -> --lr-min over the round budget)")
    p.add_argument("--lr", type=float, default=0.0, help="replace the config's (peak) lr (0: the config's)")
    p.add_argument("--lr-min", type=float, default=None, help="the cosine schedule's last lr (default 0)")
    p.add_argument("--warm-start", default="",
                   help="a runs dir of an earlier table: each job starts from that job's best checkpoint")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--compile", action="store_true",
                   help="train with the compiled fast path (model.trajectory.compiled; same maths, needs g++)")
    p.add_argument("--precision", choices=("float32", "bfloat16"), default="float32",
                   help="the training products (TrainConfig.precision; bfloat16: autocast of the encoder and "
                        "decoder trunk; selection and evaluation stay float32)")
    p.add_argument("--quick", action="store_true", help="a smoke budget (two short jobs, own runs dir)")
    return p.parse_args(argv)


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)  # so that train_job counts the interrupted job's time
    if args.quick:
        args.runs, args.rounds_scale, args.round_samples, args.max_jobs = DEFAULT_RUNS + "_quick", 0.2, 512, 2
        args.selection_samples = 128
    if args.stage in ("train", "all"):
        summaries = stage_train(args)
        print(json.dumps({"stage": "train", "jobs": len(summaries)}), flush=True)
    if args.stage in ("eval", "all"):
        from benchmarks import table1_report

        extra = ["--name", "table1_compact_quick", "--eval-samples", "256", "--bootstrap", "100", "--cxp-samples", "64",
                 "--cxp-nll-samples", "32"]
        return table1_report.main(["--cache", args.cache, "--runs", args.runs,
                                   "--round-samples", str(args.round_samples), *(extra if args.quick else [])])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
