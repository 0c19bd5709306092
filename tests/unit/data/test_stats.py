import numpy as np

from model.data.batch import SampleConfig
from model.data.cache import build_cache
from model.data.split import SplitConfig
from model.data.stats import cache_stats, format_table, speed_summary


def test_speed_summary_shares_and_histogram():
    s = speed_summary(np.array([0.0, 0.05, 0.5, 2.0, 9.0, 25.0]))
    assert s["count"] == 6 and s["parked_share"] == round(2 / 6, 4) and s["slow_share"] == 0.5
    assert s["histogram"]["0-0.1"] == 2 and s["histogram"]["20-inf"] == 1 and sum(s["histogram"].values()) == 6
    assert speed_summary(np.zeros(0)) == {"count": 0}


def test_cache_stats_on_fixture(mini_root, tmp_path):
    build_cache(mini_root, tmp_path / "c", SampleConfig(stride=5), SplitConfig(val_fraction=0.0), workers=1,
                progress=False)
    st = cache_stats(tmp_path / "c")
    train = st["splits"]["train"]
    assert train["count"] == 47 and train["files"] == 1
    # the parked car is one of the targets at each of its 11 windows
    assert train["parked_share"] == round(11 / 47, 4)
    assert st["scenarios"]["DR_Test"]["train"]["samples"] == 47 and st["skipped_short_tracks"] == 1
    assert "DR_Test" in format_table(st)
