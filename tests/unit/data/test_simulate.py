import numpy as np
import pytest

from model.data.batch import SampleConfig
from model.data.cache import build_cache, open_split
from model.data.interaction import read_recording
from model.data.lanelet2 import read_map
from model.data.simulate import simulate
from model.data.split import SplitConfig


@pytest.mark.slow
def test_simulated_root_reads_like_interaction_and_is_seeded(tmp_path):
    kw = dict(minutes=0.5, seed=3, scenarios=("roundabout", "merge"), recording_s=15.0, warmup_s=8.0)
    summary = simulate(tmp_path / "a", **kw)
    assert summary["scenarios"]["merge"]["files"] == 2 and summary["scenarios"]["roundabout"]["tracks"] > 5
    again = simulate(tmp_path / "b", **kw)
    assert again["scenarios"] == summary["scenarios"]
    rel = "train/Sim_Merge/vehicle_tracks_000.csv"
    assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
    for name in ("Sim_Roundabout", "Sim_Merge"):
        m = read_map(tmp_path / "a" / "maps" / f"{name}.osm")
        assert len(m.lanelets) > 3 and 100.0 < m.extent[0] < 1500.0
        for f in sorted((tmp_path / "a" / "train" / name).glob("*.csv")):
            rec = read_recording(f)
            xy = rec.xy[rec.present]
            xmin, ymin, xmax, ymax = m.extent
            assert np.all((xy[:, 0] > xmin - 3) & (xy[:, 0] < xmax + 3) & (xy[:, 1] > ymin - 3) & (xy[:, 1] < ymax + 3))
    manifest = build_cache(tmp_path / "a", tmp_path / "c", SampleConfig(stride=2), SplitConfig(min_val_files=1),
                           workers=1, progress=False)
    assert manifest["counts"]["total"] > 500
    batch = open_split(tmp_path / "c", "train").get_batch(np.arange(32))
    assert bool(batch.map_mask.any(-1).any(-1).all()) and bool(batch.fut_mask.all())
