"""Fixtures of the data tests: the synthetic INTERACTION-layout root (tests/fixtures/interaction_mini)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
MINI = FIXTURES / "interaction_mini"


@pytest.fixture()
def mini_root(tmp_path: Path) -> Path:
    """A writable copy of the mini data root (maps/, train/); the v1.2 file is left out."""
    root = tmp_path / "root"
    shutil.copytree(MINI / "maps", root / "maps")
    shutil.copytree(MINI / "train", root / "train")
    return root
