"""`cuae demo` end to end on a minimal budget (digits image set, a few simulated seconds, one short epoch)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]


def test_demo_runs_every_step(tmp_path):
    cmd = [sys.executable, "-m", "cuae_cli.main", "demo", "--out", str(tmp_path / "bundles"), "--minutes", "0.4",
           "--epochs", "1", "--max-samples", "64", "--image-seconds", "3", "--celeba", str(tmp_path / "no_celeba")]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["image_source"] == "digits" and summary["server_exit_codes"] == [0, 0]
    assert summary["rest_matches_grpc"] and summary["grpc_modes"] == 6
    assert Path(summary["plot"]).stat().st_size > 10_000 and Path(summary["faces"]).is_file()
    assert "open the page: http://127.0.0.1:" in proc.stdout
    assert (tmp_path / "bundles" / "trajectory" / "manifest.json").is_file()
