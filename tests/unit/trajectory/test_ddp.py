"""DistributedDataParallel training with two CPU processes on the gloo backend (started by torchrun)."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.integration
def test_two_gloo_processes_train_identical_replicas(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={_free_port()}",
           str(Path(__file__).with_name("ddp_worker.py")), str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    digests = [(tmp_path / f"rank{r}.txt").read_text() for r in (0, 1)]
    assert digests[0] == digests[1]  # gradients were all-reduced: both replicas hold the same weights
    assert (tmp_path / "bundle" / "manifest.json").is_file()  # written by rank 0


def test_the_config_batch_is_the_global_batch_split_over_ranks():
    from model.trajectory.ddp import DistInfo, rank_batch

    assert rank_batch(128, DistInfo()) == 128  # one process: the config's batch
    assert rank_batch(128, DistInfo(rank=1, world_size=2)) == 64
    assert rank_batch(129, DistInfo(rank=0, world_size=4)) == 32
    assert rank_batch(4, DistInfo(rank=0, world_size=4)) == 2  # BatchNorm needs two samples
