"""Fixtures for the trajectory model tests: one torch thread (fast on a shared CPU), small synthetic batches."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.data.batch import SampleConfig
from model.trajectory.synthetic import synthetic_batch

SMALL = SampleConfig(max_neighbours=8, max_segments=12)


class SyntheticSplit:
    """A dataset of `n` seeded synthetic SMALL samples (len, get_batch), what model.trajectory.train reads."""

    def __init__(self, n: int, seed: int) -> None:
        self.b = synthetic_batch(n, torch.Generator().manual_seed(seed), SMALL)

    def __len__(self) -> int:
        return self.b.batch_size

    def get_batch(self, idx):
        return self.b.index(torch.as_tensor(np.asarray(idx)))


@pytest.fixture(autouse=True)
def one_thread(one_torch_thread):
    yield


@pytest.fixture()
def batch():
    return synthetic_batch(6, torch.Generator().manual_seed(1), SMALL)
