import gzip
import shutil
from pathlib import Path

import numpy as np
import pytest

from model.data.batch import SampleConfig
from model.data.interaction import TrackError, read_recording, sample_times, scene_at
from tests.unit.data.conftest import MINI

V1 = MINI / "train" / "DR_Test" / "vehicle_tracks_000.csv"
V12 = MINI / "DR_Test_train.csv"
HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def test_v1_recording_merges_pedestrians_and_keeps_psi():
    rec = read_recording(V1)
    assert rec.layout == "v1" and rec.scenario == "DR_Test"
    assert rec.track_ids.tolist() == ["1", "2", "3", "4", "5", "6", "P1"]
    assert rec.agent_types[-1] == "pedestrian/bicycle" and rec.is_vehicle.tolist() == [True] * 6 + [False]
    assert rec.first_frame.tolist() == [1, 1, 1, 1, 30, 41, 11] and rec.gap_frames == 0
    parked = rec.offset[2]
    assert rec.yaw[parked] == pytest.approx(0.5) and np.allclose(rec.vel[parked], 0)  # psi, not atan2(vy, vx)
    assert rec.length_m[-1] == 1.0 and rec.length_m[3] == 9.0
    assert read_recording(V1, include_pedestrians=False).num_tracks == 6


def test_gzip_and_plain_read_identically(tmp_path):
    folder = tmp_path / "DR_Test"
    folder.mkdir()
    with open(V1, "rb") as src, gzip.open(folder / "vehicle_tracks_000.csv.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
    a, b = read_recording(V1, include_pedestrians=False), read_recording(folder / "vehicle_tracks_000.csv.gz")
    assert np.array_equal(a.xy, b.xy) and np.array_equal(a.yaw, b.yaw) and a.scenario == b.scenario


def test_v12_cases_are_separate_scenes():
    rec = read_recording(V12)
    assert rec.layout == "v1.2" and rec.scenario == "DR_Test" and rec.cases.tolist() == [1, 2]
    with pytest.raises(ValueError, match="pass case_id"):
        scene_at(rec, 10, SampleConfig())
    agents = scene_at(rec, 10, SampleConfig(), case_id=2)
    assert sorted(a.track_id for a in agents) == ["1", "2", "3", "4", "P1"]
    ped = next(a for a in agents if a.track_id == "P1")
    assert ped.length_m == 1.0 and ped.agent_type == "pedestrian/bicycle"
    # one window of 40 frames per fully observed vehicle and case, pedestrians never targets
    times = list(sample_times(rec, SampleConfig()))
    assert [(c, t, len(k)) for c, t, k in times] == [(1, 10, 4), (2, 10, 4)]


def test_targets_need_the_full_window_and_short_tracks_are_skipped():
    rec = read_recording(V1)
    times = {t0: sorted(rec.track_ids[k].tolist()) for _, t0, k in sample_times(rec, SampleConfig(stride=10))}
    assert sorted(times) == [10, 20, 30, 40, 50, 60]  # t0 - 9 >= 1 and t0 + 30 <= 90
    assert times[50] == ["1", "2", "3", "4", "6"] and "5" not in sum(times.values(), [])


def test_scene_at_masks_frames_before_a_track_starts():
    agents = {a.track_id: a for a in scene_at(read_recording(V1), 45, SampleConfig())}
    assert agents["6"].mask.tolist() == [False] * 5 + [True] * 5  # track 6 starts at frame 41
    assert agents["5"].mask.all() and agents["P1"].mask.all()  # 30..49 and 11..70 cover 36..45


def test_gap_is_masked_counted_and_never_a_target(tmp_path):
    lines = V1.read_text().splitlines()
    drop = next(i for i, ln in enumerate(lines) if ln.startswith("1,35,"))
    path = tmp_path / "vehicle_tracks_000.csv"
    path.write_text("\n".join(lines[:drop] + lines[drop + 1:]) + "\n")
    rec = read_recording(path)
    assert rec.gap_frames == 1
    for _, t0, k in sample_times(rec, SampleConfig(stride=1)):
        if t0 - 9 <= 35 <= t0 + 30:
            assert "1" not in rec.track_ids[k].tolist()
    agents = {a.track_id: a for a in scene_at(rec, 38, SampleConfig())}
    assert agents["1"].mask.tolist() == [True] * 6 + [False] + [True] * 3


def _bad(tmp_path: Path, rows: list[str], header: str = HEADER) -> Path:
    p = tmp_path / "vehicle_tracks_000.csv"
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


GOOD = "1,1,100,car,1.0,2.0,0.5,0.0,0.0,4.5,1.8"


@pytest.mark.parametrize("rows,header,needle", [
    ([GOOD, "1,2,200,car,nan,2.0,0.5,0.0,0.0,4.5,1.8"], HEADER, r":3: column 'x' is empty, NaN or infinite"),
    ([GOOD, "1,2,200,car,1.0,inf,0.5,0.0,0.0,4.5,1.8"], HEADER, r":3: column 'y'"),
    ([GOOD, "1,2,200,spaceship,1.0,2.0,0.5,0.0,0.0,4.5,1.8"], HEADER, r":3: unknown agent_type 'spaceship'"),
    ([GOOD, "1,2,200,car,1.0,abc,0.5,0.0,0.0,4.5,1.8"], HEADER, r":3: column 'y' value 'abc' is not a number"),
    ([GOOD, "1,2,200,car,1.0,2.0,0.5,0.0,0.0,4.5,1.8,7"], HEADER, r"malformed CSV.*line 3"),
    ([GOOD, GOOD], HEADER, r":3: duplicate row for track '1' frame 1"),
    ([GOOD], HEADER.replace(",vy", ""), r":1: missing columns \['vy'\]"),
    (["1,1,100,car,1.0,2.0,0.5,0.0,,4.5,1.8"], HEADER, r":2: vehicle column 'psi_rad'"),
    (["1,1.5,100,car,1.0,2.0,0.5,0.0,0.0,4.5,1.8"], HEADER, r":2: frame_id 1.5 is not an integer"),
    ([GOOD, "1,2,200,car,1.0,2.0,0.5,0.0,0.0,-4.5,1.8"], HEADER, r":3: vehicle column 'length'"),
])
def test_bad_rows_name_file_and_line(tmp_path, rows, header, needle):
    with pytest.raises(TrackError, match=r"vehicle_tracks_000\.csv.*" + needle):
        read_recording(_bad(tmp_path, rows, header))


def test_empty_and_missing_files(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(TrackError, match="empty.csv:1: empty file"):
        read_recording(tmp_path / "empty.csv")
    with pytest.raises(TrackError, match="no such file"):
        read_recording(tmp_path / "nope.csv")
    (tmp_path / "trunc.csv.gz").write_bytes(gzip.compress((HEADER + "\n" + GOOD + "\n").encode())[:-12])
    with pytest.raises(TrackError, match="trunc.csv.gz"):
        read_recording(tmp_path / "trunc.csv.gz")


@pytest.mark.realdata
def test_real_recordings_both_kinds(interaction_root):
    rec = read_recording(interaction_root / "train" / "DR_DEU_Roundabout_OF" / "vehicle_tracks_000.csv.gz")
    peds = rec.agent_types == "pedestrian/bicycle"
    assert peds.any() and all(t.startswith("P") for t in rec.track_ids[peds])
    assert rec.gap_frames == 0 and rec.first_frame.min() >= 1
    ft = read_recording(interaction_root / "train" / "DR_USA_Roundabout_FT" / "vehicle_tracks_000.csv.gz")
    assert set(ft.agent_types.tolist()) == {"car"} and ft.num_tracks > 50
    speed = np.linalg.norm(ft.vel, axis=1)
    slow = ft.present & (speed < 0.05)
    assert slow.any() and np.abs(ft.yaw[slow]).max() > 0.1  # parked cars keep their psi_rad
