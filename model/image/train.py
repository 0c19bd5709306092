"""Training of the conditional image models, resumable, plus building a full bundle (model + XP/CXP mixtures).

The loop follows the UAE setup: Adam (lr 5e-3, no weight decay), batch 64, ReduceLROnPlateau(0.5, patience 5) on the
epoch's mean training loss, the last epoch kept. Every random choice (init, shuffling, latent draws) comes from
one torch.Generator seeded by the config, so a run is reproducible. An optional `seconds_budget` stops training
mid-epoch (CPU runs). With `out_dir`, the state (weights, Adam moments, scheduler, generator, history) is written
after every epoch as out_dir/checkpoint.safetensors + checkpoint.json; `resume=True` continues from it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from model.image.bundle import save_image_bundle
from model.image.celeba import CELEBA_ATTRIBUTES, CelebAConfig, ImageSet, load_celeba
from model.image.configs import DataConfig, TrainConfig, get_config
from model.image.cvae import ConditionalImageVAE
from model.image.digits import load_digits_set
from model.image.networks import init_weights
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
    history: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0


def new_state(cfg: TrainConfig) -> TrainState:
    gen = torch.Generator().manual_seed(cfg.seed)
    model = init_weights(ConditionalImageVAE(cfg.model), gen)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=cfg.plateau_factor, patience=cfg.plateau_patience)
    return TrainState(model, opt, sched, gen)


def save_checkpoint(out_dir: Path, state: TrainState, cfg: TrainConfig) -> None:
    """Weights, Adam moments and the generator as safetensors; the rest as JSON (no pickle)."""
    tensors = {f"model.{k}": v.detach().contiguous() for k, v in state.model.state_dict().items()}
    opt_sd = state.optimizer.state_dict()
    for pid, st in opt_sd["state"].items():
        for key, val in st.items():
            tensors[f"opt.{pid}.{key}"] = torch.as_tensor(val).detach().contiguous()
    tensors["generator"] = state.generator.get_state()
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f"{CKPT}.tmp"
    save_file(tensors, str(tmp))
    meta = {
        "config": cfg.to_dict(),
        "epoch": state.epoch,
        "history": state.history,
        "seconds": state.seconds,
        "param_groups": opt_sd["param_groups"],
        "scheduler": {k: v for k, v in state.scheduler.state_dict().items() if isinstance(v, int | float | str)},
    }
    (out_dir / f"{CKPT}.json").write_text(json.dumps(meta, indent=2))
    tmp.rename(out_dir / f"{CKPT}.safetensors")


def load_checkpoint(out_dir: Path, cfg: TrainConfig) -> TrainState:
    """Restore a state written by save_checkpoint; ValueError naming the file if it belongs to another config."""
    meta_path = out_dir / f"{CKPT}.json"
    meta = json.loads(meta_path.read_text())
    if meta["config"]["model"] != cfg.to_dict()["model"]:
        raise ValueError(f"{meta_path}: checkpoint was trained with another model config; use a fresh --out")
    state = new_state(cfg)
    tensors = load_file(str(out_dir / f"{CKPT}.safetensors"))
    state.model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True)
    opt_state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, pid, key = k.split(".", 2)
            opt_state.setdefault(int(pid), {})[key] = v
    state.optimizer.load_state_dict({"state": opt_state, "param_groups": meta["param_groups"]})
    sched_sd = state.scheduler.state_dict()
    sched_sd.update(meta["scheduler"])
    state.scheduler.load_state_dict(sched_sd)
    state.generator.set_state(tensors["generator"])
    state.epoch, state.history, state.seconds = meta["epoch"], meta["history"], meta["seconds"]
    return state


def train(
    cfg: TrainConfig,
    train_set: ImageSet,
    out_dir: str | Path | None = None,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    device: str = "cpu",
) -> TrainState:
    """Train `cfg.epochs` epochs (or until `cfg.seconds_budget`) on `train_set`; returns the final state."""
    out = Path(out_dir) if out_dir is not None else None
    if resume and out is not None and (out / f"{CKPT}.json").is_file():
        state = load_checkpoint(out, cfg)
    else:
        state = new_state(cfg)
    model = state.model.to(device)
    N = len(train_set)
    if N < cfg.batch_size:
        raise ValueError(f"training set has {N} images, fewer than the batch size {cfg.batch_size}")
    start = time.perf_counter() - state.seconds
    out_of_time = False
    while state.epoch < cfg.epochs and not out_of_time:
        model.train()
        perm = torch.randperm(N, generator=state.generator)
        sums = {"loss": 0.0, "rec": 0.0, "reg": 0.0}
        n_batches = 0
        for b in range(N // cfg.batch_size):  # drop the last partial batch (BatchNorm)
            idx = perm[b * cfg.batch_size : (b + 1) * cfg.batch_size]
            x = train_set.images[idx].to(device).float() / 255.0
            a = train_set.attrs[idx].to(device)
            parts = model.loss(x, a, state.generator)
            state.optimizer.zero_grad(set_to_none=True)
            parts["loss"].backward()
            state.optimizer.step()
            for k in sums:
                sums[k] += float(parts[k].detach())
            n_batches += 1
            if cfg.seconds_budget is not None and time.perf_counter() - start > cfg.seconds_budget:
                out_of_time = True
                break
        means = {k: v / max(n_batches, 1) for k, v in sums.items()}
        state.scheduler.step(means["loss"])
        state.epoch += 1
        state.seconds = time.perf_counter() - start
        entry = {
            "epoch": state.epoch,
            "batches": n_batches,
            "seconds": round(state.seconds, 1),
            "lr": state.optimizer.param_groups[0]["lr"],
            **means,
        }
        state.history.append(entry)
        if log:
            log(json.dumps(entry))
        if out is not None:
            save_checkpoint(out, state, cfg)
    model.eval()
    return state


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
    info = {"epochs": state.epoch, "train_seconds": round(state.seconds, 1), "history": state.history[-3:]}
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
