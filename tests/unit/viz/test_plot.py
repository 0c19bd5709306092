import numpy as np
import pytest
from PIL import Image

from model.data.batch import SampleConfig
from model.data.cache import recording_samples
from model.data.interaction import read_recording
from model.data.lanelet2 import read_map
from model.viz.plot import render_sample
from tests.unit.data.conftest import MINI


def _sample():
    rec = read_recording(MINI / "train" / "DR_Test" / "vehicle_tracks_000.csv")
    polylines = read_map(MINI / "maps" / "DR_Test.osm").polylines
    arrays, _ = recording_samples(rec, polylines, SampleConfig(), only_frame=50)
    return {k: v[1] for k, v in arrays.items()}  # the turning car


def test_render_sample_with_predictions(tmp_path):
    s = _sample()
    xy = np.stack([s["fut_xy"], s["fut_xy"] * [1.0, -1.0], s["fut_xy"] * 0.5])  # (M, T, 2)
    cov = np.broadcast_to(np.diag([0.5, 0.2]), (3, 30, 2, 2))
    path = render_sample(s, tmp_path / "a.png", title="fixture", pred_xy=xy, pred_prob=np.array([0.6, 0.3, 0.1]),
                         pred_cov=cov)
    img = np.asarray(Image.open(path).convert("RGB"))
    assert img.shape[0] > 400 and len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # a real picture, not blank


def test_render_sample_without_map_or_future(tmp_path):
    s = _sample()
    s["map_mask"][:] = False
    s["fut_mask"][:] = False
    assert render_sample(s, tmp_path / "b.png", view_m=30.0).stat().st_size > 5000


@pytest.mark.realdata
def test_render_a_real_sample(interaction_root, tmp_path):
    rec = read_recording(interaction_root / "train" / "DR_DEU_Roundabout_OF" / "vehicle_tracks_000.csv.gz")
    polylines = read_map(interaction_root / "maps" / "DR_DEU_Roundabout_OF.osm").polylines
    arrays, meta = recording_samples(rec, polylines, SampleConfig(), only_frame=700)
    assert len(meta["frame_id"]) >= 1 and arrays["map_mask"].any(-1).sum(-1).min() > 20
    path = render_sample({k: v[0] for k, v in arrays.items()}, tmp_path / "real.png")
    assert path.stat().st_size > 20_000
