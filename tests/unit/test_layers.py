"""The layers contract (pyproject.toml [tool.importlinter], docs/architecture.md) holds; `make test` runs it too."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def test_import_contracts_are_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    if not exe.is_file():
        pytest.skip("import-linter is not installed in this environment (make install installs it)")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(REPO / "proto")]))
    proc = subprocess.run([str(exe), "--no-cache"], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def test_no_layer_below_the_cli_mentions_it():
    """model/, service/ and clients/ never import (nor name) the command-line package."""
    hits = [f"{p.relative_to(REPO)}" for top in ("model", "service", "clients") for p in (REPO / top).rglob("*.py")
            if "cuae_cli" in p.read_text()]
    assert hits == []
