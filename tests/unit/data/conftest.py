"""Fixtures of the data tests: the synthetic INTERACTION-layout root, generated once per session.

The root is written by tests/fixtures/make_interaction_mini.py into a temporary folder (not committed: its file
names follow the licensed INTERACTION release's, though every track in it is synthetic).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import pytest

from tests.fixtures.make_interaction_mini import write_interaction_mini

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
_SESSION_DIR = Path(tempfile.mkdtemp(prefix="cuae_interaction_mini_"))
atexit.register(shutil.rmtree, _SESSION_DIR, ignore_errors=True)
MINI = write_interaction_mini(_SESSION_DIR / "interaction_mini")


@pytest.fixture()
def mini_root(tmp_path: Path) -> Path:
    """A writable copy of the mini data root (maps/, train/); the v1.2 file is left out."""
    root = tmp_path / "root"
    shutil.copytree(MINI / "maps", root / "maps")
    shutil.copytree(MINI / "train", root / "train")
    return root
