"""Shared fixtures: paths to the real data (tests marked `realdata` skip when it is absent)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("CUAE_SHARED_DATA", REPO.parent / "shared" / "data"))

torch.set_num_threads(min(2, torch.get_num_threads()))


@pytest.fixture(scope="session")
def interaction_root() -> Path:
    root = SHARED_DATA / "interaction"
    if not root.is_dir():
        pytest.skip(f"real INTERACTION data not found at {root}")
    return root


@pytest.fixture(scope="session")
def celeba_root() -> Path:
    root = SHARED_DATA / "celeba"
    if not root.is_dir():
        pytest.skip(f"real CelebA data not found at {root}")
    return root


@contextlib.contextmanager
def torch_threads(n: int):
    """torch at `n` threads inside the block, the earlier count restored after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture()
def one_torch_thread():
    """One torch thread for the test (fast on a shared CPU, and the thread count the serving checks assume)."""
    with torch_threads(1):
        yield


@pytest.fixture()
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(0)
