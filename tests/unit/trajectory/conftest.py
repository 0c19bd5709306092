"""Fixtures for the trajectory model tests: one torch thread (fast on a shared CPU), small synthetic batches."""

from __future__ import annotations

import pytest
import torch

from model.data.batch import SampleConfig
from model.trajectory.synthetic import synthetic_batch

SMALL = SampleConfig(max_neighbours=8, max_segments=12)


@pytest.fixture(autouse=True)
def one_thread(one_torch_thread):
    yield


@pytest.fixture()
def batch():
    return synthetic_batch(6, torch.Generator().manual_seed(1), SMALL)
