import numpy as np
import pytest
import torch

from model.data.batch import SampleConfig
from model.data.cache import recording_samples
from model.data.features import fill_gaps, future_features, rotation, to_agent_frame, wrap_angle
from model.data.interaction import read_recording
from model.kinematics import rollout
from tests.unit.data.conftest import MINI


def test_frame_helpers():
    assert np.allclose(wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi / 2])), [-np.pi, -np.pi, -np.pi / 2])
    rot = rotation(np.array([np.pi / 2]))
    p = to_agent_frame(np.array([[[1.0, 3.0]]]), np.array([[1.0, 1.0]]), rot)
    assert np.allclose(p, [[[2.0, 0.0]]])  # 2 m north of a north-facing agent is straight ahead
    v = np.arange(5.0)[None, :, None].repeat(2, -1)
    m = np.array([[False, True, False, False, True]])
    assert fill_gaps(v, m)[0, :, 0].tolist() == [1, 1, 1, 1, 4]


def _rollout_error(arrays):
    xy, _, _ = rollout(torch.from_numpy(arrays["fut_actions"]).double(), torch.from_numpy(arrays["speed"]).double(),
                       torch.from_numpy(arrays["size"][:, 0]).double())
    return np.linalg.norm(xy.numpy() - arrays["fut_xy"], axis=-1)  # (B, F) m


def test_future_actions_reproduce_the_future_on_fixture_tracks():
    rec = read_recording(MINI / "train" / "DR_Test" / "vehicle_tracks_000.csv")
    arrays, meta = recording_samples(rec, None, SampleConfig(stride=5))
    assert arrays["fut_mask"].all() and len(meta["frame_id"]) == 47
    assert _rollout_error(arrays).max() < 0.01
    parked = np.asarray(meta["track_id"]) == "3"
    assert np.abs(arrays["fut_xy"][parked]).max() < 1e-6 and np.abs(arrays["fut_actions"][parked]).max() < 1e-6


def test_future_features_mask_and_frame():
    fut = np.stack([np.arange(1, 31) * 1.0, np.zeros(30)], -1)[None] + [10.0, 5.0]  # moving north-east? no: +x
    mask = np.ones((1, 30), bool)
    mask[0, 20] = False
    out = future_features(fut, np.zeros((1, 30)), mask, np.array([[10.0, 5.0]]), np.array([np.pi / 2]),
                          np.array([10.0]), np.array([4.0]), 0.1)
    assert np.allclose(out["fut_xy"][0, :3], [[0, -1], [0, -2], [0, -3]], atol=1e-6)  # east = right of north
    assert np.allclose(out["fut_yaw"][0, :3], -np.pi / 2)
    assert not out["fut_xy"][0, 20].any() and not out["fut_actions"][0, 20:].any() and out["fut_actions"][0, 5].any()


@pytest.mark.realdata
def test_future_actions_reproduce_real_futures_within_centimetres(interaction_root):
    errs = []
    for rel in ("DR_USA_Roundabout_FT/vehicle_tracks_000.csv.gz", "DR_USA_Intersection_MA/vehicle_tracks_001.csv.gz",
                "DR_CHN_Roundabout_LN/vehicle_tracks_000.csv.gz", "DR_DEU_Roundabout_OF/vehicle_tracks_000.csv.gz"):
        rec = read_recording(interaction_root / "train" / rel)
        arrays, _ = recording_samples(rec, None, SampleConfig(stride=20))
        errs.append(_rollout_error(arrays))
    e = np.concatenate(errs)  # (B, F)
    worst = e.max(axis=1)
    print(f"rollout error over {len(e)} real futures: max {worst.max():.4f} m, p99 {np.percentile(worst, 99):.4f} m, "
          f"mean {worst.mean():.5f} m; after the first step max {e[:, 1:].max():.5f} m")
    assert len(e) > 2000 and np.percentile(worst, 99) < 0.02
    # speed0 = |v| >= 0 (as the authors) can only miss in the first step (e.g. a car that starts reversing)
    assert worst.max() < 0.2 and e[:, 1:].max() < 0.01
