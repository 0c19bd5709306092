"""The CPU split between the serving process and its compute process (`Settings.pin_cpus`).

With `Settings.compute = "process"` two processes share the machine's CPUs: the parent (gRPC, conversion, admission,
batching, metrics: many short bursts on several threads) and the child (the forwards: `torch_threads` threads that
want their cores to themselves). Left to the scheduler, the parent's bursts land on the child's cores and preempt a
forward midway, and the forward migrates between cores (its weights and activations leave the core's caches). On
this project's 2-core machine, 64 closed-loop clients on `cuae serve --torch-threads 1` served 15 % more targets per
second with the child on one CPU and the parent on the other than unpinned (docs/service.md). Triton's host
policies (`--host-policy=...,cpu-cores=...`) make the same split available for its model instances.

"auto" splits when it can give the child `torch_threads` CPUs of its own and still leave the parent at least one:
the child takes the last `torch_threads` CPUs of the process's affinity mask (in the order the kernel numbers them),
the parent the rest. Nothing is pinned when `torch_threads` is 0 (torch's default uses every CPU), when the mask is
too small, or with the in-process compute thread. Pinning goes through `os.sched_setaffinity` on every thread of the
process (Linux: each thread has its own mask; threads started later inherit their creator's).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Iterable
from pathlib import Path

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class CpuSplit:
    """Which CPUs the compute child and its serving parent run on (disjoint)."""

    compute_cpus: tuple[int, ...]
    serving_cpus: tuple[int, ...]


def plan_split(mode: str, compute: str, torch_threads: int, available_cpus: Iterable[int]) -> CpuSplit | None:
    """The split `Settings.pin_cpus = mode` asks for, or None when nothing is to be pinned."""
    cpus = sorted(set(available_cpus))
    if mode != "auto" or compute != "process" or torch_threads < 1 or len(cpus) < torch_threads + 1:
        return None
    return CpuSplit(compute_cpus=tuple(cpus[-torch_threads:]), serving_cpus=tuple(cpus[:-torch_threads]))


def available_cpus() -> set[int]:
    """The CPUs this process may run on (its affinity mask; all CPUs where the platform has no masks)."""
    if hasattr(os, "sched_getaffinity"):
        return os.sched_getaffinity(0)
    return set(range(os.cpu_count() or 1))


def pin_this_process(cpus: Iterable[int]) -> int:
    """Pin every thread of this process to `cpus`; returns how many threads were pinned (0 where the platform
    cannot: no masks, or no /proc to list the threads)."""
    return pin_process("self", cpus)


def pin_process(pid: int | str, cpus: Iterable[int]) -> int:
    """Pin every thread of process `pid` ("self": this one) to `cpus`; returns how many threads were pinned. A
    thread that ends while this runs is skipped."""
    if not hasattr(os, "sched_setaffinity"):
        return 0
    mask = set(cpus)
    tasks = Path(f"/proc/{pid}/task")
    if not tasks.is_dir():
        return 0
    pinned = 0
    for entry in tasks.iterdir():
        try:
            os.sched_setaffinity(int(entry.name), mask)
            pinned += 1
        except ProcessLookupError:
            continue
    return pinned


def thread_affinities(pid: int) -> dict[int, set[int]]:
    """Each thread of process `pid` and its CPU mask (Linux; what tests and operators check)."""
    return {int(p.name): os.sched_getaffinity(int(p.name)) for p in Path(f"/proc/{pid}/task").iterdir()}
