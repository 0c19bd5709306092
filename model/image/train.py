"""Training of the conditional image models, resumable, plus building a full bundle (model + XP/CXP mixtures).

The loop follows the UAE setup: Adam (lr 5e-3, no weight decay), batch 64, ReduceLROnPlateau(0.5, patience 5) on the
epoch's mean training loss, the last epoch kept; or (cfg.lr_schedule "cosine") a cosine decay to cfg.lr_min over
the budget's progress, set before every step. Every random choice (init, shuffling, latent draws) comes from
one torch.Generator seeded by the config, so a run is reproducible. An optional `seconds_budget` stops training
mid-epoch (CPU runs). With `out_dir`, the state (weights, Adam moments, scheduler, generator, history) is written
after every epoch as out_dir/checkpoint.safetensors + checkpoint.json; `resume=True` continues from it.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from model.image.bundle import save_image_bundle
from model.image.celeba import CELEBA_ATTRIBUTES, CelebAConfig, ImageSet, load_celeba
from model.image.configs import DataConfig, TrainConfig, get_config
from model.image.cvae import ConditionalImageVAE, CVAEConfig
from model.image.digits import load_digits_set
from model.image.networks import init_weights, set_conv_precision
from model.image.step import batch_images, make_optimizer, prepare_model, resident_images, train_step
from model.image.xp import collect_encodings, fit_cxp, fit_xp

CKPT = "checkpoint"


def load_split(data: DataConfig, split: str, max_samples: int | None = None) -> ImageSet:
    """The configured image set for `split` ("train" | "valid")."""
    if data.source == "digits":
        return load_digits_set(split, max_samples)
    return load_celeba(
        CelebAConfig(data.root, split=split, crop=data.crop, max_samples=max_samples, workers=data.workers)
    )


@dataclass
class TrainState:
    model: ConditionalImageVAE
    optimizer: torch.optim.Adam
    scheduler: torch.optim.lr_scheduler.ReduceLROnPlateau
    generator: torch.Generator
    epoch: int = 0
    history: list[dict[str, float]] = field(default_factory=list)  # one entry per finished epoch
    seconds: float = 0.0
    curve: list[dict[str, float]] = field(default_factory=list)  # validation points (eval_every_batches)
    perm: torch.Tensor | None = None  # the running epoch's order (mid-epoch resume)
    batch_in_epoch: int = 0
    sums: dict[str, float] = field(default_factory=dict)  # the running epoch's loss sums

    def images_seen(self, n_batches_epoch: int, batch_size: int) -> int:
        """Training images seen so far, the running epoch's batches included (a budget may end mid-epoch)."""
        return (self.epoch * n_batches_epoch + self.batch_in_epoch) * batch_size


def new_state(cfg: TrainConfig) -> TrainState:
    gen = torch.Generator().manual_seed(cfg.seed)
    model = prepare_model(init_weights(ConditionalImageVAE(cfg.model), gen), cfg.step)
    opt = make_optimizer(model, cfg.lr, cfg.step)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=cfg.plateau_factor, patience=cfg.plateau_patience)
    return TrainState(model, opt, sched, gen)


def save_checkpoint(out_dir: Path, state: TrainState, cfg: TrainConfig) -> None:
    """Weights, Adam moments, the generator and the running epoch's order as safetensors; the rest as JSON."""
    tensors = {f"model.{k}": v.detach().contiguous() for k, v in state.model.state_dict().items()}
    opt_sd = state.optimizer.state_dict()
    for pid, st in opt_sd["state"].items():
        for key, val in st.items():
            tensors[f"opt.{pid}.{key}"] = torch.as_tensor(val).detach().contiguous()
    tensors["generator"] = state.generator.get_state()
    if state.perm is not None:
        tensors["perm"] = state.perm.contiguous()
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f"{CKPT}.tmp"
    save_file(tensors, str(tmp))
    meta = {
        "config": cfg.to_dict(),
        "epoch": state.epoch,
        "history": state.history,
        "curve": state.curve,
        "batch_in_epoch": state.batch_in_epoch,
        "sums": state.sums,
        "seconds": state.seconds,
        "param_groups": opt_sd["param_groups"],
        "scheduler": {k: v for k, v in state.scheduler.state_dict().items() if isinstance(v, int | float | str)},
    }
    tmp.rename(out_dir / f"{CKPT}.safetensors")
    (out_dir / f"{CKPT}.json").write_text(json.dumps(meta, indent=2))


def load_checkpoint(out_dir: Path, cfg: TrainConfig) -> TrainState:
    """Restore a state written by save_checkpoint; ValueError naming the file if it belongs to another config."""
    meta_path = out_dir / f"{CKPT}.json"
    meta = json.loads(meta_path.read_text())
    stored = asdict(CVAEConfig.from_dict(dict(meta["config"]["model"])))  # fields added since get their defaults
    if stored != cfg.to_dict()["model"]:
        raise ValueError(f"{meta_path}: checkpoint was trained with another model config; use a fresh --out")
    state = new_state(cfg)
    tensors = load_file(str(out_dir / f"{CKPT}.safetensors"))
    state.model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True)
    state.model.to(memory_format=cfg.step.memory_format)
    opt_state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, pid, key = k.split(".", 2)
            opt_state.setdefault(int(pid), {})[key] = v
    groups = [{**g, "fused": cfg.step.fused_adam or None} for g in meta["param_groups"]]
    state.optimizer.load_state_dict({"state": opt_state, "param_groups": groups})
    sched_sd = state.scheduler.state_dict()
    sched_sd.update(meta["scheduler"])
    state.scheduler.load_state_dict(sched_sd)
    state.generator.set_state(tensors["generator"])
    state.epoch, state.history, state.seconds = meta["epoch"], meta["history"], meta["seconds"]
    state.curve = meta.get("curve", [])
    state.batch_in_epoch, state.sums = meta.get("batch_in_epoch", 0), meta.get("sums", {})
    state.perm = tensors.get("perm") if state.batch_in_epoch > 0 else None
    return state


def budget_progress(cfg: TrainConfig, elapsed_s: float, batches_done: int, n_batches_epoch: int) -> float:
    """The share of the training budget spent, in [0, 1]: the larger of elapsed / seconds_budget (when there is a
    time budget) and batches / (epochs * batches per epoch), so the schedule ends where training ends."""
    share = batches_done / max(cfg.epochs * n_batches_epoch, 1)
    if cfg.seconds_budget is not None and cfg.seconds_budget > 0:
        share = max(share, elapsed_s / cfg.seconds_budget)
    return min(share, 1.0)


def cosine_lr(cfg: TrainConfig, progress: float) -> float:
    """cfg.lr at progress 0 falling to cfg.lr_min at 1 along half a cosine."""
    return cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1.0 + math.cos(math.pi * progress))


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


@torch.no_grad()
def validation_loss(model: ConditionalImageVAE, images: torch.Tensor, attrs: torch.Tensor, seed: int) -> dict:
    """Mean loss parts on a fixed validation set (eval mode, fixed latent draws from `seed`), batches of 128."""
    model.eval()
    gen = torch.Generator().manual_seed(seed)
    sums = {"loss": 0.0, "rec": 0.0, "reg": 0.0}
    n = images.shape[0]
    for i in range(0, n, 128):
        parts = model.loss(images[i : i + 128], attrs[i : i + 128], gen)
        for k in sums:
            sums[k] += float(parts[k]) * min(128, n - i)
    model.train()
    return {f"valid_{k}": v / n for k, v in sums.items()}


def train(
    cfg: TrainConfig,
    train_set: ImageSet,
    out_dir: str | Path | None = None,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    device: str = "cpu",
    valid_set: ImageSet | None = None,
) -> TrainState:
    """Train `cfg.epochs` epochs (or until `cfg.seconds_budget`) on `train_set`; returns the final state.

    With `valid_set` and cfg.eval_every_batches > 0, every that many batches the validation loss on the first
    cfg.valid_images of `valid_set` joins state.curve, and (with `out_dir`) a checkpoint is written, so a run
    resumes mid-epoch."""
    out = Path(out_dir) if out_dir is not None else None
    if resume and out is not None and (out / f"{CKPT}.json").is_file():
        state = load_checkpoint(out, cfg)
    else:
        state = new_state(cfg)
    prepare_model(state.model, cfg.step)
    model = state.model.to(device)
    N = len(train_set)
    if N < cfg.batch_size:
        raise ValueError(f"training set has {N} images, fewer than the batch size {cfg.batch_size}")
    images, attrs_all = resident_images(train_set.images, cfg.step).to(device), train_set.attrs.to(device)
    val = _resident_validation(cfg, valid_set, device)
    start = time.perf_counter() - state.seconds
    out_of_time = False
    n_batches_epoch = N // cfg.batch_size  # drop the last partial batch (BatchNorm)
    while state.epoch < cfg.epochs and not out_of_time:
        model.train()
        if state.perm is None:
            state.perm, state.batch_in_epoch, state.sums = torch.randperm(N, generator=state.generator), 0, {}
        sums = {k: torch.zeros((), device=device) for k in ("loss", "rec", "reg")}
        for b in range(state.batch_in_epoch, n_batches_epoch):
            if cfg.lr_schedule == "cosine":
                progress = budget_progress(cfg, time.perf_counter() - start, state.epoch * n_batches_epoch + b,
                                           n_batches_epoch)
                set_lr(state.optimizer, cosine_lr(cfg, progress))
            idx = state.perm[b * cfg.batch_size : (b + 1) * cfg.batch_size].to(device)
            parts = train_step(
                model, state.optimizer, batch_images(images, idx, cfg.step), attrs_all[idx], state.generator
            )
            for k in sums:
                sums[k] += parts[k]
            state.batch_in_epoch = b + 1
            if val is not None and state.batch_in_epoch % cfg.eval_every_batches == 0:
                _fold(state, sums)
                _curve_point(state, cfg, model, val, start, n_batches_epoch, log)
                if out is not None:
                    save_checkpoint(out, state, cfg)
            if cfg.seconds_budget is not None and time.perf_counter() - start > cfg.seconds_budget:
                out_of_time = True
                break
        _fold(state, sums)
        done = state.batch_in_epoch
        if out_of_time and done < n_batches_epoch:
            state.seconds = time.perf_counter() - start
            if out is not None:
                save_checkpoint(out, state, cfg)  # mid-epoch: a resumed run finishes this epoch
            break
        _end_epoch(state, cfg, done, time.perf_counter() - start, log)
        if out is not None:
            save_checkpoint(out, state, cfg)
    set_conv_precision(model, None)  # the returned model (mixture fits, bundles) runs in float32
    model.eval()
    return state


def _resident_validation(cfg: TrainConfig, valid_set: ImageSet | None,
                         device: str) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The first cfg.valid_images of `valid_set` on `device` (images, attributes), when a curve is asked for."""
    if valid_set is None or cfg.eval_every_batches <= 0:
        return None
    n_val = min(cfg.valid_images, len(valid_set))
    return resident_images(valid_set.images[:n_val], cfg.step).to(device), valid_set.attrs[:n_val].to(device)


def _end_epoch(state: TrainState, cfg: TrainConfig, done: int, seconds: float,
               log: Callable[[str], None] | None) -> None:
    """A finished epoch of `done` batches: the plateau scheduler's step, the history entry, a fresh order next."""
    means = {k: state.sums.get(k, 0.0) / max(done, 1) for k in ("loss", "rec", "reg")}
    if cfg.lr_schedule == "plateau":
        state.scheduler.step(means["loss"])
    state.epoch += 1
    state.seconds = seconds
    entry = {
        "epoch": state.epoch,
        "batches": done,
        "seconds": round(state.seconds, 1),
        "lr": state.optimizer.param_groups[0]["lr"],
        **means,
    }
    state.history.append(entry)
    state.perm, state.batch_in_epoch, state.sums = None, 0, {}
    if log:
        log(json.dumps(entry))


def _fold(state: TrainState, sums: dict[str, torch.Tensor]) -> None:
    """Move the on-device loss sums into the state's running epoch sums (one host sync)."""
    for k, v in sums.items():
        state.sums[k] = state.sums.get(k, 0.0) + float(v)
        v.zero_()


def _curve_point(state, cfg, model, val, start, n_batches_epoch, log) -> None:
    point = {
        "epoch": round(state.epoch + state.batch_in_epoch / n_batches_epoch, 3),
        "samples_seen": state.images_seen(n_batches_epoch, cfg.batch_size),
        "seconds": round(time.perf_counter() - start, 1),
        "train_loss": state.sums["loss"] / state.batch_in_epoch,  # running mean over this epoch so far
        "train_rec": state.sums["rec"] / state.batch_in_epoch,
        "lr": state.optimizer.param_groups[0]["lr"],
        **validation_loss(model, val[0], val[1], cfg.seed + 7),
    }
    state.curve.append(point)
    if log:
        log(json.dumps(point))


def fit_mixtures(model: ConditionalImageVAE, train_set: ImageSet, cfg: TrainConfig, device: str = "cpu"):
    """XP and CXP mixtures over the training set's paired encodings (model.image.xp)."""
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    z_post, z_prior = collect_encodings(model, train_set.images, train_set.attrs, cfg.expost, gen, device=device)
    return fit_xp(z_post, cfg.expost, gen), fit_cxp(z_post, z_prior, cfg.expost, gen)


def attribute_names_for(data: DataConfig, train_set: ImageSet) -> list[str]:
    if data.source == "celeba" and list(train_set.attribute_names) != list(CELEBA_ATTRIBUTES):
        raise ValueError(f"{data.root}: attribute names differ from the official 40 CelebA attributes")
    return list(train_set.attribute_names)


def write_bundle(
    out_dir: str | Path,
    state: TrainState,
    cfg: TrainConfig,
    train_set: ImageSet,
    xp=None,
    cxp=None,
    extra: dict[str, Any] | None = None,
) -> Path:
    dataset = {
        "source": cfg.data.source,
        "n_train": len(train_set),
        "crop": cfg.data.crop,
        "meta": {k: v for k, v in train_set.meta.items() if k != "root"},
    }
    seen = state.images_seen(len(train_set) // cfg.batch_size, cfg.batch_size)
    info = {"epochs": state.epoch, "images_seen": seen, "train_seconds": round(state.seconds, 1),
            "history": state.history[-3:]}
    return save_image_bundle(
        out_dir,
        state.model.cpu(),
        name=cfg.name,
        attribute_names=attribute_names_for(cfg.data, train_set),
        expost_cfg=cfg.expost,
        xp=xp,
        cxp=cxp,
        dataset=dataset,
        extra={**info, **(extra or {})},
    )


def build_bundle_from_preset(
    preset: str, out_dir: str | Path, data_root: str | Path | None, seconds_budget: float | None, seed: int = 0
) -> Path:
    """Train the named preset within `seconds_budget`, fit XP/CXP and write the bundle to `out_dir`."""
    cfg = get_config(preset)
    cfg.seed = seed
    cfg.seconds_budget = seconds_budget
    if data_root is not None:
        cfg.data.root = str(data_root)
    train_set = load_split(cfg.data, "train", cfg.data.max_samples)
    state = train(cfg, train_set)
    xp, cxp = fit_mixtures(state.model, train_set, cfg)
    return write_bundle(out_dir, state, cfg, train_set, xp, cxp)


def build_digits_bundle(out_dir: str | Path, seconds_budget: float = 60, seed: int = 0) -> Path:
    """Train a tiny CUAE on the packaged digits set within `seconds_budget`, fit XP/CXP, and write the bundle."""
    return build_bundle_from_preset("image_digits_cuae", out_dir, None, seconds_budget, seed)


def build_celeba_bundle(out_dir: str | Path, data_root: str | Path, seconds_budget: float = 300, seed: int = 0) -> Path:
    """Train a quick CUAE on CelebA at `data_root` within `seconds_budget` (demo; never committed)."""
    return build_bundle_from_preset("celeba_cuae_demo", out_dir, data_root, seconds_budget, seed)
