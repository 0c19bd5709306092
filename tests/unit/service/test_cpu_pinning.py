"""service.cpu_pinning: which CPUs the compute child and the serving parent get, and pinning every thread."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from service.cpu_pinning import CpuSplit, cpu_quota, plan_split, thread_affinities
from tests.conftest import REPO


def test_the_child_takes_the_last_torch_threads_cpus_and_the_parent_the_rest():
    assert plan_split("auto", "process", 1, {0, 1}) == CpuSplit(compute_cpus=(1,), serving_cpus=(0,))
    assert plan_split("auto", "process", 4, [3, 9, 5, 7, 11, 13]) == CpuSplit((7, 9, 11, 13), (3, 5))


@pytest.mark.parametrize(("mode", "compute", "threads", "cpus"), [
    ("off", "process", 1, {0, 1}),  # asked not to
    ("auto", "thread", 1, {0, 1}),  # one process: nothing to split
    ("auto", "process", 0, {0, 1, 2, 3}),  # torch's default thread count uses every CPU
    ("auto", "process", 2, {0, 1}),  # no CPU left for the parent
    ("auto", "process", 1, {5}),  # one CPU
])
def test_nothing_is_pinned_where_the_split_has_no_room_or_is_off(mode, compute, threads, cpus):
    assert plan_split(mode, compute, threads, cpus) is None


_PIN_IN_A_CHILD = """
import sys, threading, time
from service.cpu_pinning import pin_this_process
ready = threading.Event()
threading.Thread(target=lambda: (ready.set(), time.sleep(60)), daemon=True).start()  # a thread from before
ready.wait()
n = pin_this_process([{cpu}])
later = threading.Thread(target=lambda: time.sleep(60), daemon=True)
later.start()  # a thread from after: it inherits the mask
print(n, flush=True)
sys.stdin.readline()
"""


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_pinning_reaches_every_thread_before_and_after_it():
    cpu = max(os.sched_getaffinity(0))
    proc = subprocess.Popen([sys.executable, "-c", _PIN_IN_A_CHILD.format(cpu=cpu)], cwd=REPO,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        pinned = int(proc.stdout.readline())
        masks = thread_affinities(proc.pid)
        assert pinned == 2 and len(masks) == 3  # main and the earlier thread pinned; the later one inherited
        assert all(mask == {cpu} for mask in masks.values())
    finally:
        proc.kill()
        proc.wait()


def test_a_cpu_quota_below_the_mask_means_the_mask_is_shared_and_nothing_is_pinned():
    assert plan_split("auto", "process", 1, range(64), cpu_quota=2.0) is None  # a 2-CPU pod on a 64-core node
    assert plan_split("auto", "process", 1, {0, 1}, cpu_quota=2.0) == CpuSplit((1,), (0,))  # the quota is the mask
    assert plan_split("auto", "process", 1, {0, 1}, cpu_quota=None) == CpuSplit((1,), (0,))


@pytest.mark.parametrize(("files", "quota"), [
    ({"cpu.max": "max 100000\n"}, None),  # cgroup v2, no quota
    ({"cpu.max": "250000 100000\n"}, 2.5),
    ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),  # cgroup v1, no quota
    ({"cpu,cpuacct/cpu.cfs_quota_us": "400000\n", "cpu,cpuacct/cpu.cfs_period_us": "100000\n"}, 4.0),
    ({"cpu.max": "garbage\n"}, None),  # unreadable: treated as no quota
    ({}, None),  # no cgroup files at all
])
def test_the_cgroup_cpu_quota_is_read_from_v2_or_v1_files(tmp_path, files, quota):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert cpu_quota(tmp_path) == quota


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this platform")
def test_a_refused_pinning_is_logged_not_raised(caplog):
    from service.cpu_pinning import pin_process

    impossible = {max(os.sched_getaffinity(0)) + 4096}  # no such CPU: the kernel answers EINVAL
    assert pin_process("self", impossible) == 0
    assert "refused" in caplog.text
