"""The CPU split between the serving process and its compute process (`Settings.pin_cpus`, default "auto").

With `Settings.compute = "process"` two processes share the machine's CPUs: the parent (gRPC, conversion, admission,
batching, metrics: many short bursts on several threads) and the child (the forwards: `torch_threads` threads that
want their cores to themselves). Left to the scheduler, the parent's bursts can land on the child's core and
preempt a forward midway, and the forward can migrate between cores. Triton's host policies
(`--host-policy=...,cpu-cores=...`) offer the same placement for its model instances. Measured on this project's
2-core shared VM (`python -m benchmarks.serve_load`, pinned and unpinned servers interleaved; docs/service.md,
"CPU split"): +4-5 % targets/s at 8 and 64 clients over nine paired rounds in three runs (+17 % in one run, 0 % in
another), and a lower p99 at 64 clients in all three.

"auto" splits when it can give the child `torch_threads` CPUs of its own and still leave the parent at least one:
the child takes the last `torch_threads` CPUs of the process's affinity mask (in the order the kernel numbers them),
the parent the rest. Nothing is pinned when `torch_threads` is 0 (torch's default uses every CPU), when the mask is
too small, when the cgroup's CPU quota is smaller than the mask (a container on a bigger node: the mask is not the
server's own, and pinning would tie the child to one CPU that other work shares), or with the in-process compute
thread. Pinning goes through `os.sched_setaffinity` on every thread of the process (Linux: each thread has its own
mask; threads started later inherit their creator's); where the kernel refuses it (a cpuset that changed, a
sandbox), a warning is logged and the process runs where the scheduler puts it.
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


def plan_split(mode: str, compute: str, torch_threads: int, available_cpus: Iterable[int],
               cpu_quota: float | None = None) -> CpuSplit | None:
    """The split `Settings.pin_cpus = mode` asks for, or None when nothing is to be pinned. `cpu_quota` (CPUs'
    worth of time the cgroup may use, None = no quota): below the mask's size the mask is not this server's own
    (a container on a bigger node), and nothing is pinned."""
    cpus = sorted(set(available_cpus))
    if mode != "auto" or compute != "process" or torch_threads < 1 or len(cpus) < torch_threads + 1:
        return None
    if cpu_quota is not None and cpu_quota < len(cpus):
        return None
    return CpuSplit(compute_cpus=tuple(cpus[-torch_threads:]), serving_cpus=tuple(cpus[:-torch_threads]))


CGROUP_ROOT = Path("/sys/fs/cgroup")


def cpu_quota(root: Path = CGROUP_ROOT) -> float | None:
    """The CPU quota of this process's cgroup in CPUs (cgroup v2 `cpu.max`, v1 `cpu.cfs_quota_us` over
    `cpu.cfs_period_us`, as a container sees its own cgroup at the root), None where there is none or it cannot
    be read."""
    try:
        v2 = root / "cpu.max"
        if v2.is_file():
            quota, period = v2.read_text().split()[:2]
            return None if quota == "max" else int(quota) / int(period)
        for v1 in (root / "cpu", root / "cpu,cpuacct"):
            if (v1 / "cpu.cfs_quota_us").is_file():
                quota_us = int((v1 / "cpu.cfs_quota_us").read_text())
                return None if quota_us < 0 else quota_us / int((v1 / "cpu.cfs_period_us").read_text())
    except (OSError, ValueError):
        return None
    return None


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
    thread that ends while this runs is skipped; a refusal (permission, CPUs outside the cpuset) is logged and ends
    the pinning, never raised: placement is an optimisation."""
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
        except OSError as exc:
            log.warning("CPU pinning of process %s to CPUs %s refused (%s); the scheduler places it", pid,
                        sorted(mask), exc)
            break
    return pinned


def descendant_pids(pid: int) -> list[int]:
    """Every process below `pid` (Linux /proc: a server's compute child, tritonserver and its stub under PyTriton)."""
    out, todo = [], [pid]
    while todo:
        for task in Path(f"/proc/{todo.pop()}/task").iterdir():
            kids = [int(k) for k in (task / "children").read_text().split()]
            out += kids
            todo += kids
    return out


def thread_affinities(pid: int) -> dict[int, set[int]]:
    """Each thread of process `pid` and its CPU mask (Linux; what tests and operators check)."""
    return {int(p.name): os.sched_getaffinity(int(p.name)) for p in Path(f"/proc/{pid}/task").iterdir()}
