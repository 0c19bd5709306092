"""The image training step and its CPU speed-ups, plus a side-by-side throughput measurement.

Profiled on this machine (torch.profiler, width 1/4, batch 64, K = 4 decodes per image): ConvTranspose2d backward
and forward dominate (about 70 % of the step), then BatchNorm and LeakyReLU, then the per-parameter Adam loop.
The fast recipe (`StepConfig`), each part switchable so the benchmark can compare it with the reference in one run:
    channels_last   model and batches in NHWC (oneDNN's native layout; no reorders around every conv)
    precision       "bf16": the conv stacks of encoder and decoder under CPU autocast (AMX / AVX512-BF16 kernels);
                    the linear heads, latents, sigma points, KL and the MSE stay float32 (networks.conv_autocast)
    fused_adam      torch's fused Adam kernel instead of one Python-level update per parameter tensor
    threads         intra-op threads (both cores)
and, in the loop, the training images decoded once and held in memory as float32 [0, 1] in the chosen layout, so a
step only gathers its batch (no per-step uint8 conversion), and no per-step host synchronisation beyond the loss
value. The reference recipe is the previous round's: float32 NCHW, per-parameter Adam, one thread, uint8 batches.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch

from model.image.cvae import ConditionalImageVAE
from model.image.networks import set_conv_precision

PRECISIONS = ("fp32", "bf16")


@dataclass
class StepConfig:
    precision: str = "fp32"
    channels_last: bool = False
    fused_adam: bool = False
    threads: int | None = None  # None = leave torch's setting alone

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}; got {self.precision!r}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1; got {self.threads}")

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def conv_dtype(self) -> torch.dtype | None:
        return torch.bfloat16 if self.precision == "bf16" else None

    @property
    def memory_format(self) -> torch.memory_format:
        return torch.channels_last if self.channels_last else torch.contiguous_format


REFERENCE = StepConfig(precision="fp32", channels_last=False, fused_adam=False, threads=1)
FAST = StepConfig(precision="bf16", channels_last=True, fused_adam=True, threads=None)


def prepare_model(model: ConditionalImageVAE, cfg: StepConfig) -> ConditionalImageVAE:
    """Layout and conv precision of `model` as configured (in place); sets the thread count."""
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    set_conv_precision(model, cfg.conv_dtype)
    return model.to(memory_format=cfg.memory_format)


def make_optimizer(model: ConditionalImageVAE, lr: float, cfg: StepConfig) -> torch.optim.Adam:
    return torch.optim.Adam(model.parameters(), lr=lr, weight_decay=0.0, fused=cfg.fused_adam or None)


def resident_images(images_u8: torch.Tensor, cfg: StepConfig) -> torch.Tensor:
    """(N, 3, 64, 64) uint8 -> float32 [0, 1] in the configured layout, once for the whole run."""
    return (images_u8.float() / 255.0).contiguous(memory_format=cfg.memory_format)


def batch_images(images: torch.Tensor, idx: torch.Tensor, cfg: StepConfig) -> torch.Tensor:
    """The batch `idx` of a resident float set, or of a uint8 set (converted per step, the reference path)."""
    x = images[idx]
    if x.dtype == torch.uint8:
        x = x.float() / 255.0
    return x.contiguous(memory_format=cfg.memory_format)


def train_step(
    model: ConditionalImageVAE,
    optimizer: torch.optim.Optimizer,
    images: torch.Tensor,
    attrs: torch.Tensor,
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """One optimizer step on a prepared batch; returns the detached loss parts (no host sync here)."""
    parts = model.loss(images, attrs, generator)
    optimizer.zero_grad(set_to_none=True)
    parts["loss"].backward()
    optimizer.step()
    return {k: v.detach() for k, v in parts.items()}


def measure_throughput(
    make_model,
    configs: dict[str, StepConfig],
    images_u8: torch.Tensor,
    attrs: torch.Tensor,
    batch_size: int,
    steps: int,
    seed: int = 0,
) -> dict[str, dict]:
    """Training samples/s of each step recipe on the same real batches, measured round-robin (one step of each
    recipe per round, after one warm-up step each) so load changes on a shared CPU hit all recipes alike.
    `make_model()` returns a fresh, identically initialised model."""
    n = images_u8.shape[0]
    g = torch.Generator().manual_seed(seed)
    batches = [torch.randperm(n, generator=g)[:batch_size] for _ in range(steps + 1)]
    runs = {}
    for name, cfg in configs.items():
        model = prepare_model(make_model(), cfg).train()
        data = resident_images(images_u8, cfg) if cfg.channels_last or cfg.precision != "fp32" else images_u8
        runs[name] = (cfg, model, make_optimizer(model, 1e-4, cfg), data, torch.Generator().manual_seed(seed))
    seconds = dict.fromkeys(configs, 0.0)
    for r in range(steps + 1):
        for name, (cfg, model, opt, data, gen) in runs.items():
            if cfg.threads is not None:
                torch.set_num_threads(cfg.threads)
            t0 = time.perf_counter()
            x = batch_images(data, batches[r], cfg)
            parts = train_step(model, opt, x, attrs[batches[r]], gen)
            float(parts["loss"])
            if r > 0:  # round 0 is the warm-up
                seconds[name] += time.perf_counter() - t0
    return {
        name: {"samples_per_s": round(steps * batch_size / seconds[name], 2), "step": configs[name].to_dict()}
        for name in configs
    }
