"""The demo page in a real headless browser (Debian's chromium) against `cuae serve --rest` in a subprocess.

The page's `?autorun=1` samples faces and predicts the first demo scene on load, then sets body[data-state] to
"done"; the test reads the DOM chromium dumps after the scripts ran. Skipped when chromium is not installed
(`apt-get install -y chromium`).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from google.protobuf import json_format

from clients.grpc_client import ClientConfig, CuaeClient
from tests.integration.service_helpers import free_port, make_bundles, make_scene

pytestmark = [pytest.mark.integration, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install -y chromium)")
def test_page_samples_faces_and_draws_modes(tmp_path):
    traj, img = make_bundles(tmp_path)
    scenes = tmp_path / "scenes.json"
    scene = json_format.MessageToDict(make_scene(5), preserving_proto_field_name=True)
    scenes.write_text(json.dumps([{"title": "synthetic 5", "request": {"scene": scene}}]))
    port = free_port()
    # REST and gRPC in one process (the gRPC server lives in the REST app's lifespan, sharing the batcher)
    cmd = [sys.executable, "-m", "cuae_cli", "serve", "--rest", "--rest-port", str(port), "--grpc-port", "0",
           "--metrics-port", "0",
           "--trajectory-bundle", str(traj), "--image-bundle", str(img), "--demo-scenes", str(scenes),
           "--torch-threads", "1"]
    server = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(server.stdout.readline())
        assert ready["rest_port"] == port
        with CuaeClient(ClientConfig(f"127.0.0.1:{ready['grpc_port']}", timeout_s=20)) as client:
            assert client.health() == "SERVING"
        dom = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--virtual-time-budget=20000", "--dump-dom", f"http://127.0.0.1:{port}/?autorun=1"],
            capture_output=True, text=True, timeout=120, check=True,
        ).stdout
    finally:
        server.terminate()
        code = server.wait(30)
    assert code == 0  # SIGTERM: drained, clean exit
    state = re.search(r'<body data-state="([^"]*)"', dom)
    assert state and state.group(1) == "done", (state.group(1) if state else dom[:2000])
    assert len(re.findall(r'<img class="face" src="data:image/png;base64,', dom)) == 6  # default 6 samples
    assert len(re.findall(r'<tr class="mode">', dom)) == 4 * 6  # 4 agents x 6 modes listed with probabilities
    assert "method sigma:" in dom
