"""`cuae predict` against a running server: a hand-written INTERACTION v1 recording, and (realdata) a shared one."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from cuae_cli.commands import predict as cli
from tests.integration.service_helpers import make_bundles, start_server

pytestmark = pytest.mark.integration


def write_recording(path: Path) -> Path:
    """Three cars driving along x at 10 Hz for 2 s (INTERACTION v1 columns)."""
    rows = ["track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"]
    for tid, (y, v) in enumerate([(0.0, 10.0), (3.5, 8.0), (-3.5, 12.0)], start=1):
        for f in range(1, 21):
            rows.append(f"{tid},{f},{f * 100},car,{v * f * 0.1:.3f},{y},{v},0,0,4.5,1.8")
    path.write_text("\n".join(rows) + "\n")
    return path


def args(**kw) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    flat = []
    for k, v in kw.items():
        flat += [f"--{k.replace('_', '-')}", str(v)]
    return parser.parse_args(flat)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    traj, _ = make_bundles(tmp_path_factory.mktemp("b"))
    srv = start_server(traj, None)
    yield srv
    srv.close()


def test_predict_prints_modes_of_a_recording(server, tmp_path, capsys):
    rec = write_recording(tmp_path / "vehicle_tracks_000.csv")
    assert cli.run(args(server=server.target, recording=rec, frame=15, agents="1,3")) == 0
    out = capsys.readouterr().out.strip().splitlines()
    result = json.loads(out[-1])
    assert [a["agent_id"] for a in result["agents"]] == ["1", "3"]
    modes = result["agents"][0]["modes"]
    assert len(modes) == 6 and np.isclose(sum(m["probability"] for m in modes), 1.0)
    assert len(modes[0]["xy_m"]) == 30
    assert sum(" mode " in line for line in out[1:-1]) == 12


def test_predict_names_bad_flags(server, tmp_path):
    from cuae_cli.common import UsageError

    rec = write_recording(tmp_path / "vehicle_tracks_000.csv")
    with pytest.raises(UsageError, match="--agents"):
        cli.run(args(server=server.target, recording=rec, frame=15, agents="99"))
    with pytest.raises(UsageError, match="--recording"):
        cli.run(args(server=server.target, recording=tmp_path / "nope.csv", frame=15))


@pytest.mark.realdata
def test_predict_on_a_shared_recording_with_its_map(interaction_root, tmp_path, capsys):
    from model.data.interaction import read_recording

    traj, _ = make_bundles(tmp_path)
    rec_path = sorted((interaction_root / "train" / "DR_USA_Roundabout_FT").glob("vehicle_tracks_000.csv*"))[0]
    srv = start_server(traj, None, maps=[interaction_root / "maps" / "DR_USA_Roundabout_FT.osm"])
    try:
        rec = read_recording(rec_path)
        frame = int(np.median(rec.first_frame)) + 20
        assert cli.run(args(server=srv.target, recording=rec_path, frame=frame)) == 0
        result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert result["agents"] and all(len(a["modes"]) == 6 for a in result["agents"])
    finally:
        srv.close()


def test_predict_autoware_json_prints_predicted_objects(server, tmp_path, capsys):
    from tests.fixtures.autoware_messages import hand_made_history

    path = tmp_path / "tracked.json"
    path.write_text(json.dumps({"tracked_objects": hand_made_history()}))
    assert cli.run(args(server=server.target, autoware_json=path)) == 0
    out = capsys.readouterr().out.strip().splitlines()
    predicted = json.loads(out[-1])
    assert predicted["header"]["frame_id"] == "map"
    assert [o["object_id"]["uuid"] for o in predicted["objects"]] == [[1] * 16, [2] * 16]  # the vehicles
    for obj in predicted["objects"]:
        paths = obj["kinematics"]["predicted_paths"]
        assert len(paths) == 6 and np.isclose(sum(p["confidence"] for p in paths), 1.0)
        assert all(len(p["path"]) == 31 and p["time_step"] == {"nanosec": 100_000_000, "sec": 0} for p in paths)
        assert paths[0]["path"][0] == obj["kinematics"]["initial_pose_with_covariance"]["pose"]


def test_predict_autoware_json_names_bad_input(server, tmp_path):
    from cuae_cli.common import UsageError
    from cuae_cli.main import main

    bad = tmp_path / "bad.json"
    bad.write_text('[{"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "map"}, "objects": [{}]}]')
    with pytest.raises(UsageError, match=r"tracked_objects\[0\]\.objects\[0\]\.object_id: missing"):
        cli.run(args(server=server.target, autoware_json=bad))
    bad.write_text("[\n{")
    with pytest.raises(UsageError, match="line 2"):
        cli.run(args(server=server.target, autoware_json=bad))
    with pytest.raises(UsageError, match="exactly one of --recording"):
        cli.run(args(server=server.target))
    assert main(["predict", "--server", server.target, "--autoware-json", str(tmp_path / "none.json")]) == 2
