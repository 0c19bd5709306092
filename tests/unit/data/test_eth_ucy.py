import numpy as np
import pytest

from model.data.eth_ucy import ETH_UCY_CONFIG, eth_ucy_samples, read_eth_ucy
from model.data.interaction import TrackError
from tests.unit.data.conftest import FIXTURES

MINI_ETH = FIXTURES / "eth_ucy" / "mini.txt"


def test_reads_tracks_at_2_5_hz():
    rec = read_eth_ucy(MINI_ETH)
    assert rec.layout == "eth_ucy" and rec.track_ids.tolist() == ["1", "2", "3"]
    assert set(rec.agent_types.tolist()) == {"pedestrian"} and rec.last_frame.tolist() == [24, 24, 24]
    assert np.allclose(rec.vel[rec.offset[0] : rec.offset[1]], [1.2, 0.0], atol=0.02)
    assert rec.yaw[rec.offset[2]] == pytest.approx(np.pi / 2)  # pedestrian 3 walks +y


def test_samples_follow_the_8_12_protocol():
    arrays, meta = eth_ucy_samples(MINI_ETH)
    assert ETH_UCY_CONFIG.history_frames == 8 and ETH_UCY_CONFIG.future_frames == 12
    assert len(meta["frame_id"]) == 3 * 6  # t0 = 7 .. 12 for each 25-frame track
    assert arrays["hist_xy"].shape[1:] == (8, 2) and arrays["fut_xy"].shape[1:] == (12, 2)
    first = list(meta["track_id"]).index("1")
    assert np.allclose(arrays["fut_xy"][first, -1], [12 * 0.4 * 1.2, 0.0], atol=0.02)
    assert arrays["neigh_mask"][first].any(-1).sum() == 2


@pytest.mark.parametrize("text,needle", [
    ("0 1 0.0 0.0\n10 1 0.5\n", ":2: expected 4 fields"),
    ("0 1 0.0 0.0\n10 1 x 0.0\n", ":2: non-numeric"),
    ("0 1 nan 0.0\n", ":1: NaN or infinite"),
    ("0 1 0.0 0.0\n15 1 0.0 0.0\n", ":2: frame 15 is not a multiple of the frame step 10"),
    ("0 1.5 0.0 0.0\n", ":1: frame and agent_id must be integers"),
    ("0 1 0.0 0.0\n0 1 1.0 0.0\n", "duplicate row for track '1' frame 0"),
    ("\n", "no rows"),
])
def test_bad_lines_name_file_and_line(tmp_path, text, needle):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(TrackError, match=needle):
        read_eth_ucy(p)
