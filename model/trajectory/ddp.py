"""Multi-process training with PyTorch's own DistributedDataParallel, started by `torchrun`.

`setup()` reads torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK); with WORLD_SIZE <= 1 (a plain run) nothing
is initialised and every helper is a no-op. Backend: nccl on CUDA, gloo on CPU (the tests run two CPU processes).
The config's batch size is the global batch: each rank steps on `rank_batch` = batch / world samples, so a DDP run
takes the optimizer steps of one process at the same learning rate (BatchNorm statistics are per rank, over that
rank's share). Each rank trains on its own contiguous share of every epoch's (identically seeded) permutation,
trimmed to equal length so that all ranks run the same number of steps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def setup() -> DistInfo:
    """Initialise the process group when launched by torchrun (idempotent)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    info = DistInfo(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    return info


def device_for(info: DistInfo, device: torch.device) -> torch.device:
    """One GPU per local rank on CUDA; the CPU otherwise."""
    if info.enabled and device.type == "cuda":
        torch.cuda.set_device(info.local_rank)
        return torch.device("cuda", info.local_rank)
    return device


def wrap(model: torch.nn.Module, info: DistInfo, device: torch.device) -> torch.nn.Module:
    if not info.enabled:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def shard(order: np.ndarray, info: DistInfo) -> np.ndarray:
    """This rank's equal share of `order` (the remainder is dropped so every rank runs the same steps)."""
    if not info.enabled:
        return order
    per_rank = len(order) // info.world_size
    return order[info.rank * per_rank : (info.rank + 1) * per_rank]


def rank_batch(batch_size: int, info: DistInfo) -> int:
    """This rank's share of the global `batch_size` (at least 2: BatchNorm needs two samples in training)."""
    return max(2, batch_size // info.world_size) if info.enabled else batch_size


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def cleanup(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()
