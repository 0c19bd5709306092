"""clients/cpp: build the CMake project against Debian's gRPC, run its examples against a live server, and compare
with the Python client: the same scene gives bit-identical modes, and cuae/autoware.h maps the same messages to the
same scene as clients/autoware.py.

Needs cmake, g++, protoc, grpc_cpp_plugin and the grpc++ headers (.ci/run installs them: libgrpc++-dev
protobuf-compiler-grpc cmake g++); skips with the missing one named otherwise. The build directory is
$CUAE_CPP_BUILD_DIR or clients/cpp/build (ignored by git, kept between runs so a rebuild is incremental).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cuae_proto.v1 import predictor_pb2 as pb
from google.protobuf import json_format

from clients import autoware
from clients.grpc_client import CuaeClient
from tests.fixtures.autoware_messages import hand_made_history
from tests.integration.service_helpers import free_port, make_bundles, make_scene, start_server

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
CSV_COLUMNS = "agent_id,agent_type,length_m,width_m,t_s,x_m,y_m,heading_rad,speed_mps"


def _missing_tools() -> str | None:
    for tool in ("cmake", "g++", "protoc", "grpc_cpp_plugin"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt: cmake g++ protobuf-compiler-grpc libgrpc++-dev)"
    if not Path("/usr/include/grpcpp/grpcpp.h").exists():
        return "grpc++ headers are not installed (apt: libgrpc++-dev)"
    return None


@pytest.fixture(scope="module")
def binaries() -> Path:
    missing = _missing_tools()
    if missing:
        pytest.skip(missing)
    build = Path(os.environ.get("CUAE_CPP_BUILD_DIR", REPO / "clients" / "cpp" / "build"))
    nice = ["nice", "-n", "10"]
    subprocess.run([*nice, "cmake", "-S", str(REPO / "clients" / "cpp"), "-B", str(build),
                    "-DCMAKE_BUILD_TYPE=Release"], check=True, capture_output=True, timeout=300)
    done = subprocess.run([*nice, "cmake", "--build", str(build), "-j2"], capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return build


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    traj, _ = make_bundles(tmp_path_factory.mktemp("b"))
    srv = start_server(traj, None)
    yield srv
    srv.close()


def write_csv(scene: pb.Scene, path: Path) -> Path:
    """The scene's agents as CSV rows (repr: the shortest text that reads back as the same double)."""
    rows = [CSV_COLUMNS]
    for a in scene.agents:
        for s in a.states:
            rows.append(",".join([a.agent_id, a.agent_type, repr(a.length_m), repr(a.width_m), repr(s.t_s),
                                  repr(s.x_m), repr(s.y_m), repr(s.heading_rad), repr(s.speed_mps)]))
    path.write_text("\n".join(rows) + "\n")
    return path


def scene_from_csv(path: Path, scene_id: str, targets: list[str]) -> pb.Scene:
    """What the Python side sends for the same CSV (float(): correctly rounded, as strtod)."""
    lines = path.read_text().splitlines()
    assert lines[0] == CSV_COLUMNS
    scene = pb.Scene(header=pb.Header(frame_id="map"), scene_id=scene_id, target_ids=targets)
    agents: dict[str, pb.Agent] = {}
    for line in lines[1:]:
        aid, typ, length, width, *state = line.split(",")
        if aid not in agents:
            agents[aid] = scene.agents.add(agent_id=aid, agent_type=typ, length_m=float(length), width_m=float(width))
        t, x, y, h, v = map(float, state)
        agents[aid].states.add(t_s=t, x_m=x, y_m=y, heading_rad=h, speed_mps=v)
    return scene


def run(binary: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(binary), *args], capture_output=True, text=True, timeout=timeout)


def python_modes(resp: pb.PredictTrajectoriesResponse) -> list[dict]:
    return [{"agent_id": a.agent_id, "modes": [{"probability": m.probability,
                                                "xy_m": [[p.x_m, p.y_m] for p in m.points]} for m in a.modes]}
            for a in resp.agents]


@pytest.mark.parametrize("stream", [False, True])
def test_cpp_predict_matches_the_python_client_bit_for_bit(binaries, server, tmp_path, stream):
    # the scene without its inline map: the CSV carries agent states only
    scene = make_scene(3, n_agents=5, n_lines=0)
    csv = write_csv(scene, tmp_path / "scene.csv")
    extra = ["--stream", "3"] if stream else []
    done = run(binaries / "cuae_predict", "--server", server.target, "--csv", str(csv), "--targets", "a0,a2",
               "--scene-id", "cpp", *extra)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.strip().splitlines()
    cpp = json.loads(lines[-1])
    assert sum(" mode " in line for line in lines) == 12  # printed with their probabilities
    with CuaeClient(server.target) as client:
        resp = client.predict(scene_from_csv(csv, "cpp", ["a0", "a2"]))
    assert cpp["scene_id"] == "cpp" and cpp["bundle_hash"] == resp.model.bundle_hash
    assert cpp["agents"] == python_modes(resp)  # == on floats parsed from 17 digits: bit-identical


def test_cpp_predict_names_bad_input_and_reports_server_errors(binaries, server, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text(CSV_COLUMNS + "\na0,car,4.5,1.8,0,1.0,abc,0,5\n")
    done = run(binaries / "cuae_predict", "--server", server.target, "--csv", str(bad))
    assert done.returncode == 2 and f"{bad}:2: column y_m: not a number" in done.stderr
    done = run(binaries / "cuae_predict", "--server", server.target, "--csv", str(bad), "--stream", "0")
    assert done.returncode == 2 and "--stream" in done.stderr
    csv = write_csv(make_scene(1, n_lines=0), tmp_path / "ok.csv")
    done = run(binaries / "cuae_predict", "--server", server.target, "--csv", str(csv), "--targets", "nobody")
    assert done.returncode == 1 and "code 3" in done.stdout and "scene.target_ids[0]" in done.stdout  # INVALID_ARGUMENT


def test_cpp_client_retries_unavailable_within_its_deadline(binaries, tmp_path):
    csv = write_csv(make_scene(1, n_lines=0), tmp_path / "ok.csv")
    port = free_port()  # nothing listens: every attempt is UNAVAILABLE
    done = run(binaries / "cuae_predict", "--server", f"127.0.0.1:{port}", "--csv", str(csv), "--timeout-ms", "1500")
    assert done.returncode == 1 and "code 14" in done.stdout


def test_cpp_autoware_mapping_matches_the_python_one(binaries, server):
    done = run(binaries / "cuae_autoware_demo", "--server", server.target)
    assert done.returncode == 0, done.stdout + done.stderr
    scene_json, predicted_json = done.stdout.strip().splitlines()[-2:]
    cpp_scene = json_format.Parse(scene_json, pb.Scene())
    history = hand_made_history()
    py_scene = autoware.scene_from_tracked_objects(history)
    assert cpp_scene == py_scene  # every field, every double
    with CuaeClient(server.target) as client:
        py = autoware.predicted_objects(client.predict(py_scene), history[-1])
    cpp = json.loads(predicted_json)
    assert cpp["frame_id"] == "map"
    assert [o["uuid"] for o in cpp["objects"]] == [bytes(o["object_id"]["uuid"]).hex() for o in py["objects"]]
    for c, p in zip(cpp["objects"], py["objects"], strict=True):
        for cp, pp in zip(c["paths"], p["kinematics"]["predicted_paths"], strict=True):
            last = pp["path"][-1]
            assert cp["poses"] == len(pp["path"]) == 31
            assert cp["time_step_ns"] == pp["time_step"]["sec"] * 10**9 + pp["time_step"]["nanosec"]
            assert cp["last"] == [last["position"]["x"], last["position"]["y"], last["orientation"]["z"],
                                  last["orientation"]["w"]]
            # float32 in the C++ struct (as in the ROS message), float64 in the dict
            assert cp["confidence"] == float(np.float32(pp["confidence"]))


def test_cpp_client_over_mutual_tls(binaries, tmp_path):
    from tests.integration.test_grpc_tls import OPENSSL, make_pki

    if OPENSSL is None:
        pytest.skip("openssl CLI not installed")
    make_pki(tmp_path)
    traj, _ = make_bundles(tmp_path / "b")
    srv = start_server(traj, None, tls_cert=tmp_path / "server.pem", tls_key=tmp_path / "server.key",
                       tls_client_ca=tmp_path / "ca.pem")
    try:
        csv = write_csv(make_scene(2, n_lines=0), tmp_path / "s.csv")
        port = srv.target.split(":")[1]
        base = [str(binaries / "cuae_predict"), "--server", f"localhost:{port}", "--csv", str(csv), "--tls-ca",
                str(tmp_path / "ca.pem")]
        done = subprocess.run([*base, "--tls-cert", str(tmp_path / "client.pem"), "--tls-key",
                               str(tmp_path / "client.key")], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stdout + done.stderr
        assert json.loads(done.stdout.strip().splitlines()[-1])["agents"]
        refused = subprocess.run([*base, "--timeout-ms", "2000"], capture_output=True, text=True, timeout=60)
        assert refused.returncode == 1  # no client certificate: the handshake fails
    finally:
        srv.close()
