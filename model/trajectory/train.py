"""Training loop for the trajectory CVAE family (paper schedule; reference-implementation.md section 8).

Adam (AdamW with weight decay 0, as the authors), lr 1e-4 halved at epochs 10, 15, 20, 25 (1-based; 40 epochs with
milestones 20..35 for GMM), gradient-norm clipping at 1.0, batch 64, a fresh seeded permutation of the training
samples every epoch. Every epoch writes `checkpoints/last/` (a loadable bundle plus the optimizer, scheduler and
epoch in `train_state.*`), evaluates a fixed validation subset (prior-path minADE, the selection metric) and copies
the bundle to `checkpoints/best/` when it improved; `log.csv` gets one row per epoch with every loss term.
`resume=True` continues from `checkpoints/last/`. The final bundle is `bundle/` (= the last epoch, as the authors).
Other schedules (TrainConfig.schedule): "plateau" (halve on a stale validation minADE, stop at the P-th time) and
"cosine" (lr -> lr_min over the epochs); `init_from` starts a run from another run's weights (a warm restart).

Under `torchrun` (WORLD_SIZE > 1) the model is wrapped in DistributedDataParallel (model.trajectory.ddp); each rank
takes its shard of every epoch's permutation and rank 0 alone writes files.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from model.checkpoint import BundleError
from model.data.batch import TrajectoryBatch
from model.trajectory import ddp
from model.trajectory.bundle import init_model, load_model, save_bundle
from model.trajectory.compiled import compile_fast_path, uncompile
from model.trajectory.config import ModelConfig
from model.trajectory.cvae import TrajectoryCVAE, set_fast_path, set_train_precision
from model.trajectory.losses import compute_loss

TRAIN_STATE = "train_state"


class Dataset(Protocol):
    def __len__(self) -> int: ...

    def get_batch(self, indices: np.ndarray) -> TrajectoryBatch: ...


@dataclass
class TrainOptions:
    epochs: int | None = None  # None: the config's
    max_samples: int | None = None  # cap on training samples (a fixed seeded subset); None: the config's (0 = all)
    batch_size: int | None = None
    device: str = "auto"
    seed: int = 0
    resume: bool = False
    val_samples: int = 512  # fixed validation subset scored every epoch
    progress: bool = True
    time_budget_s: float | None = None  # stop after the epoch that crosses this wall time (for benchmarks)
    # a warm start: a bundle or checkpoint of the same architecture whose weights start the run (the optimizer and
    # the schedule start afresh); ignored when resuming this run's own checkpoint
    init_from: str | None = None
    # compile the fast path's dense parts (model.trajectory.compiled; same maths, needs a C++ compiler)
    compile: bool = False
    precision: str | None = None  # None: the config's train.precision ("float32" | "bfloat16")
    data_manifest: dict[str, Any] = field(default_factory=dict)


@dataclass
class TrainResult:
    bundle: Path
    best_bundle: Path
    history: list[dict[str, float]]
    samples_per_s: float
    train_samples: int
    model: TrajectoryCVAE | None = None  # this process's trained model (identical on every DDP rank)


def resolve_device(device: str) -> torch.device:
    """'auto' -> cuda when available, else cpu; anything else is passed to torch.device."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: CUDA is not available on this machine")
    return dev


def effective_config(cfg: ModelConfig, opts: TrainOptions) -> ModelConfig:
    """The config with the command-line overrides applied (stored in the bundle)."""
    t = cfg.train
    changes: dict[str, Any] = {}
    if opts.epochs is not None:
        changes["epochs"] = opts.epochs
    if opts.batch_size is not None:
        changes["batch_size"] = opts.batch_size
    if opts.max_samples is not None:
        changes["max_samples"] = opts.max_samples
    if opts.precision is not None:
        changes["precision"] = opts.precision

    return cfg.replace(train=dataclasses.replace(t, **changes)) if changes else cfg


def training_indices(n_total: int, max_samples: int, seed: int) -> np.ndarray:
    """All indices, or a fixed seeded subset of `max_samples` of them (sorted)."""
    if max_samples <= 0 or max_samples >= n_total:
        return np.arange(n_total)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_total, size=max_samples, replace=False))


def epoch_generator(seed: int, rank: int, epoch: int, device: torch.device) -> torch.Generator:
    """The training draws (latent samples, random sigma pairs) of one epoch on one rank, seeded from all three: a
    run resumed at any epoch draws what the uninterrupted run drew, with no generator state in the checkpoint."""
    state = np.random.SeedSequence([seed, rank, epoch]).generate_state(2, dtype=np.uint32)
    return torch.Generator(device=device).manual_seed(int(state[0]) << 32 | int(state[1]))


def epoch_order(indices: np.ndarray, epoch: int, round_samples: int, seed: int) -> np.ndarray:
    """The training order of one epoch: a fresh seeded permutation of `indices`, or with round_samples > 0 the
    epoch-th slice of round_samples from a chain of seeded permutations (every sample once before any repeats)."""
    n = len(indices)
    if round_samples <= 0:
        return indices[np.random.default_rng([seed, epoch]).permutation(n)]
    start, parts = epoch * round_samples, []
    while sum(len(p) for p in parts) < round_samples:
        k, offset = divmod(start, n)
        perm = np.random.default_rng([seed, k]).permutation(n)
        take = perm[offset : offset + round_samples - sum(len(p) for p in parts)]
        parts.append(take)
        start += len(take)
    return indices[np.concatenate(parts)]


def plateau_step(history: list[dict[str, float]], cfg: ModelConfig) -> tuple[bool, bool]:
    """The "plateau" schedule from the validation history: (halve the lr now, stop now).

    An epoch is stale when its validation minADE is not below (1 - plateau_min_rel) x the best before it; each
    stale epoch halves the lr, and the plateau_patience-th stale epoch stops the run.
    """
    t = cfg.train
    vals = [row["val_minADE"] for row in history]
    if t.schedule != "plateau" or len(vals) < 2 or any(math.isnan(v) for v in vals):
        return False, False
    stale = [v >= (1.0 - t.plateau_min_rel) * min(vals[:i]) for i, v in enumerate(vals) if i > 0]
    return stale[-1], stale[-1] and sum(stale) >= t.plateau_patience


def make_optimizer(model: torch.nn.Module, cfg: ModelConfig) -> tuple[torch.optim.Optimizer, Any]:
    t = cfg.train
    # fused: one kernel per parameter instead of a dozen small ops (the same update rule)
    opt = torch.optim.AdamW(model.parameters(), lr=t.lr, weight_decay=t.weight_decay,
                            fused=next(model.parameters()).device.type in ("cpu", "cuda"))
    if t.schedule == "cosine":  # one step per epoch: epoch e (0-based) at lr_min + (lr - lr_min)(1 + cos(pi e/E)) / 2
        return opt, torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(t.epochs, 1), eta_min=t.lr_min)
    # MultiStepLR steps once per epoch; our milestones are 1-based epochs (halve *at* epoch 10 -> after 9 steps)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=[m - 1 for m in t.milestones], gamma=t.gamma)
    return opt, sched


# ------------------------------------------------------------------------------------------------ checkpoint state


def save_train_state(path: Path, opt: torch.optim.Optimizer, sched: Any, epoch: int, extra: dict[str, Any]) -> None:
    """Optimizer tensors -> train_state.safetensors; scalars, param groups, scheduler, epoch -> train_state.json."""
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{k}"] = v
    save_file(tensors, str(path / f"{TRAIN_STATE}.safetensors"))
    info = {"epoch": epoch, "param_groups": sd["param_groups"], "scalars": scalars,
            "scheduler": {k: v for k, v in sched.state_dict().items() if k != "_get_lr_called_within_step"}, **extra}
    (path / f"{TRAIN_STATE}.json").write_text(json.dumps(info, indent=2, sort_keys=True, default=list))


def load_train_state(path: Path, opt: torch.optim.Optimizer, sched: Any) -> dict[str, Any]:
    info = json.loads((path / f"{TRAIN_STATE}.json").read_text())
    tensors = load_file(str(path / f"{TRAIN_STATE}.safetensors"))
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    for key, v in info["scalars"].items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": info["param_groups"]})
    sched_state = dict(info["scheduler"])
    if "milestones" in sched_state and isinstance(sched_state["milestones"], list):
        from collections import Counter

        sched_state["milestones"] = Counter({int(m): 1 for m in sched_state["milestones"]})
    sched.load_state_dict(sched_state)
    return info


# ------------------------------------------------------------------------------------------------------- the loop


def _resume_identity(cfg: ModelConfig) -> dict[str, Any]:
    """What a resumed run must share with its checkpoint: the config minus the epoch count and the plateau patience
    (it may train longer, or stop later) and minus the inference-time settings (inference.*, the sampling rule at
    inference: they change no trained parameter, only how the selection minADE and the bundle predict)."""
    d = cfg.to_dict()
    if cfg.train.schedule != "cosine":  # the cosine schedule's length is its shape: it may not change
        d["train"].pop("epochs")
    d["train"].pop("plateau_patience")
    d.pop("inference")
    d["sampling"].pop("infer_heuristic")
    return d


def _architecture(cfg: ModelConfig) -> dict[str, Any]:
    """What a warm start must share with its source: everything but the name, the schedule and inference."""
    d = _resume_identity(cfg)
    d.pop("train")
    d.pop("name")
    return d


def warm_start(cfg: ModelConfig, source: str | Path) -> TrajectoryCVAE:
    """A model of `cfg` holding the trained weights of the bundle or checkpoint at `source`."""
    try:
        src, _, _, _ = load_model(source, require_mixture=False)
    except BundleError as exc:
        raise ValueError(f"--init-from: {exc}") from None
    if _architecture(src.cfg) != _architecture(cfg):
        raise ValueError(f"--init-from {source}: trained with another architecture, loss or sample layout than "
                         f"{cfg.name}")
    core = init_model(cfg, 0)
    core.load_state_dict(src.state_dict())
    return core


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="batch", leave=False, dynamic_ncols=True)


@torch.no_grad()
def validation_min_ade(model: TrajectoryCVAE, val_ds: Dataset | None, n: int, device: torch.device) -> float:
    """Prior-path minADE over the first `n` validation samples (eval mode); nan without a validation set."""
    if val_ds is None or len(val_ds) == 0 or n <= 0:
        return math.nan
    from model.metrics import min_ade
    from model.trajectory.inference import predict_modes

    model.eval()
    total, count = 0.0, 0
    idx = np.arange(min(n, len(val_ds)))
    for start in range(0, len(idx), 256):
        batch = val_ds.get_batch(idx[start : start + 256]).to(device)
        # CXP models have no mixture during training: score the clusters of their prior samples
        method = "clusters" if model.cfg.inference.method == "cxp" else None
        pred = predict_modes(model, batch, method=method)
        total += float(min_ade(pred.xy, batch.fut_xy, batch.fut_mask).sum())
        count += batch.batch_size
    return total / max(count, 1)


def train_epoch(
    model: torch.nn.Module,
    core: TrajectoryCVAE,
    ds: Dataset,
    order: np.ndarray,
    opt: torch.optim.Optimizer,
    cfg: ModelConfig,
    generator: torch.Generator,
    device: torch.device,
    bar_desc: str,
    show: bool,
    on_batch: Callable[[dict[str, float]], None] | None = None,
    batch_size: int | None = None,
) -> dict[str, float]:
    """One pass over `order` (this rank's indices) in batches of `batch_size` (default: the config's); returns the
    mean of every loss term."""
    model.train()
    bs = batch_size or cfg.train.batch_size
    sums: dict[str, float] = {}
    n_batches = 0
    bar = _progress(math.ceil(len(order) / bs), bar_desc, show)
    for batch in _prefetched(ds, order, bs, device):
        out = model(batch, generator)
        loss, logs = compute_loss(cfg, out, batch.fut_xy, batch.fut_mask)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        logs["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(core.parameters(), cfg.train.grad_clip))
        opt.step()
        for k, v in logs.items():
            sums[k] = sums.get(k, 0.0) + v
        n_batches += 1
        if bar is not None:
            bar.set_postfix({k: f"{v:.3g}" for k, v in logs.items() if k in ("loss", "rec", "kl", "grad_norm")})
            bar.update(1)
        if on_batch is not None:
            on_batch(logs)
    if bar is not None:
        bar.close()
    return {k: v / max(n_batches, 1) for k, v in sums.items()}


def _prefetched(ds: Dataset, order: np.ndarray, bs: int, device: torch.device) -> Iterator[TrajectoryBatch]:
    """The batches of `order` in sequence, each gathered by a worker thread while the previous one trains.

    Batches of fewer than two samples are skipped (BatchNorm needs two in training).
    """
    chunks = [order[i : i + bs] for i in range(0, len(order), bs) if len(order[i : i + bs]) >= 2]
    if not chunks:
        return
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(ds.get_batch, chunks[0])
        for nxt in chunks[1:]:
            batch = pending.result()
            pending = pool.submit(ds.get_batch, nxt)
            yield batch.to(device)
        yield pending.result().to(device)


class _Curves:
    """TensorBoard event files beside log.csv (when the tensorboard package is installed)."""

    def __init__(self, out: Path, enabled: bool) -> None:
        self.writer = None
        if enabled:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is in the train extra; the CSV log is always written
                return
            self.writer = SummaryWriter(str(out / "tb"))

    def add(self, row: dict[str, float], step: int) -> None:
        if self.writer is not None:
            for k, v in row.items():
                if k != "epoch" and isinstance(v, (int, float)) and math.isfinite(v):
                    self.writer.add_scalar(k, v, step)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _stopped(history: list[dict[str, float]], cfg: ModelConfig) -> bool:
    """The plateau schedule's stop rule has fired on this history."""
    return plateau_step(history, cfg)[1]


def _append_csv(path: Path, row: dict[str, float]) -> None:
    new = not path.exists()
    keys = sorted(row)
    if not new:
        with open(path) as fh:
            header = next(csv.reader(fh), [])
        keys = header + [k for k in sorted(row) if k not in header] if header else keys
    with open(path, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow(row)


def _initial_model(cfg: ModelConfig, opts: TrainOptions, resume_from: Path | None) -> TrajectoryCVAE:
    """The model a run starts from: its last checkpoint (resume; it must share the run's config), the warm-start
    bundle (--init-from), or a seeded initialisation."""
    if resume_from is not None:
        core, _, _, _ = load_model(resume_from, require_mixture=False)
        if _resume_identity(core.cfg) != _resume_identity(cfg):
            raise ValueError(f"--resume: {resume_from} was trained with a different config; use a new --out")
        return core
    if opts.init_from:
        return warm_start(cfg, opts.init_from)
    return init_model(cfg, opts.seed)


def _apply_plateau_rule(history: list[dict[str, float]], cfg: ModelConfig, opt: torch.optim.Optimizer) -> None:
    """After the round history[-1]: halve the lr when the plateau schedule says so; mark the round where it stops."""
    halve, _ = plateau_step(history, cfg)
    if halve:
        for group in opt.param_groups:
            group["lr"] *= 0.5
    history[-1]["stop"] = float(_stopped(history, cfg))


def _export_bundle(last_dir: Path, bundle_dir: Path) -> None:
    """The final bundle: the last checkpoint without its optimizer state."""
    if not last_dir.exists():  # resumed after the last epoch: nothing new was trained
        raise ValueError(f"{last_dir}: no checkpoint to export")
    if bundle_dir.exists():
        shutil.rmtree(bundle_dir)
    shutil.copytree(last_dir, bundle_dir, ignore=shutil.ignore_patterns(f"{TRAIN_STATE}.*"))


def train(
    cfg: ModelConfig, train_ds: Dataset, val_ds: Dataset | None, out_dir: str | Path, opts: TrainOptions | None = None
) -> TrainResult:
    """Train `cfg` on `train_ds`, writing checkpoints, logs and the final bundle under `out_dir`."""
    opts = opts or TrainOptions()
    cfg = effective_config(cfg, opts)
    out = Path(out_dir)
    dist = ddp.setup()
    device = ddp.device_for(dist, resolve_device(opts.device))
    is_main = dist.rank == 0
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
    last_dir, best_dir = out / "checkpoints" / "last", out / "checkpoints" / "best"
    start_epoch, best, history = 0, math.inf, []
    resuming = opts.resume and (last_dir / f"{TRAIN_STATE}.json").is_file()
    core = _initial_model(cfg, opts, last_dir if resuming else None).to(device)
    model = ddp.wrap(core, dist, device)
    opt, sched = make_optimizer(core, cfg)
    if resuming:
        info = load_train_state(last_dir, opt, sched)
        start_epoch, best, history = info["epoch"], info.get("best", math.inf), info.get("history", [])
    indices = training_indices(len(train_ds), cfg.train.max_samples, opts.seed)
    set_fast_path(core, True)  # same maths as the plain modules (tests/unit/trajectory/test_fast_path.py)
    set_train_precision(core, cfg.train.precision)  # tests/unit/trajectory/test_train_precision.py
    if opts.compile:
        compile_fast_path(core)  # tests/unit/trajectory/test_compiled.py
    curves = _Curves(out, is_main)
    t_train, n_seen = 0.0, 0
    wall0 = time.perf_counter()
    for epoch in range(start_epoch, cfg.train.epochs):
        if _stopped(history, cfg):
            break
        order = ddp.shard(epoch_order(indices, epoch, cfg.train.round_samples, opts.seed), dist)
        t0 = time.perf_counter()
        gen = epoch_generator(opts.seed, dist.rank, epoch, device)
        logs = train_epoch(model, core, train_ds, order, opt, cfg, gen, device,
                           f"{cfg.name} epoch {epoch + 1}/{cfg.train.epochs}", opts.progress and is_main,
                           batch_size=ddp.rank_batch(cfg.train.batch_size, dist))
        t_train += time.perf_counter() - t0
        n_seen += len(order)
        sched.step()
        if is_main:
            val = validation_min_ade(core, val_ds, opts.val_samples, device)
            row = {"epoch": epoch + 1, "lr": opt.param_groups[0]["lr"], "val_minADE": val,
                   "epoch_s": time.perf_counter() - t0, **logs}
            history.append(row)
            _apply_plateau_rule(history, cfg, opt)
            _append_csv(out / "log.csv", row)
            curves.add(row, int(epoch + 1) * len(order) * dist.world_size)
            improved = not math.isnan(val) and val < best
            best = val if improved else best
            manifest = {**opts.data_manifest, "train_samples": int(len(indices))}
            save_bundle(last_dir, core.eval(), cfg, data_manifest=manifest, metrics=row)
            save_train_state(last_dir, opt, sched, epoch + 1, {"best": best, "history": history})
            if improved or not best_dir.exists():
                save_bundle(best_dir, core.eval(), cfg, data_manifest=manifest, metrics=row)
            if opts.progress:
                terms = " ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch")
                print(f"[{cfg.name}] epoch {epoch + 1}/{cfg.train.epochs} {terms}", flush=True)
        ddp.barrier(dist)
        if opts.time_budget_s is not None and time.perf_counter() - wall0 > opts.time_budget_s:
            break
    curves.close()
    set_train_precision(set_fast_path(uncompile(core), False), "float32")
    bundle_dir = out / "bundle"
    if is_main:
        _export_bundle(last_dir, bundle_dir)
    ddp.cleanup(dist)
    sps = n_seen * dist.world_size / t_train if t_train > 0 else math.nan
    return TrainResult(bundle_dir, best_dir, history, sps, int(len(indices)), core)
