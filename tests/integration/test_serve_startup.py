"""`cuae serve` start-up, as an operator sees it: a SIGTERM during the warm-up is kept (the server stops after
the warm-up, without its ready line, exit 0, nothing left listening), on every transport."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from model.trajectory.bundle import make_random_bundle

pytestmark = pytest.mark.integration

# `cuae serve` with a warm-up that announces itself and then takes 3 s longer, so that a signal lands inside it
SLOW_WARM_UP = """
import sys, time
from pathlib import Path
from service.predictor import Predictor
warm_up = Predictor._warm_up
def slow(self):
    Path(sys.argv[1]).write_text("warming")
    time.sleep(3.0)
    warm_up(self)
Predictor._warm_up = slow
from cuae_cli.main import main
sys.exit(main(sys.argv[2:]))
"""


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


@pytest.mark.parametrize("transports", [[], ["--rest"], ["--rest", "--no-grpc"]], ids=["grpc", "grpc+rest", "rest"])
def test_a_sigterm_during_the_warm_up_stops_the_server_after_it(tmp_path, transports):
    bundle = make_random_bundle(tmp_path / "traj", variant="tiny", seed=0)
    marker = tmp_path / "warming"
    ports = _free_ports(3)
    cmd = [sys.executable, "-c", SLOW_WARM_UP, str(marker), "serve", "--trajectory-bundle", str(bundle),
           "--grpc-port", str(ports[0]), "--metrics-port", str(ports[1]), "--rest-port", str(ports[2]),
           "--compute", "thread", "--drain-delay-s", "0", *transports]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    try:
        deadline = time.monotonic() + 120
        while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert marker.exists(), proc.communicate(timeout=30)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert not [line for line in out.splitlines() if json.loads(line).get("event") == "ready"], out
    assert "Traceback" not in err, err
    for port in ports:
        with socket.socket() as s, pytest.raises(ConnectionRefusedError):
            s.connect(("127.0.0.1", port))
