import numpy as np
import pytest

from model.metrics import calibration_bins
from model.viz.reliability import plot_reliability


def test_plot_reliability_writes_a_png(tmp_path):
    bins = calibration_bins(np.array([0.2, 0.8, 0.85]), np.array([0.0, 1.0, 1.0]))
    out = plot_reliability(bins, tmp_path / "a" / "r.png", title="row", ece=0.1)
    assert out.read_bytes()[:4] == b"\x89PNG"
    plot_reliability(bins, tmp_path / "u.png", weighted=False)
    assert (tmp_path / "u.png").stat().st_size > 0


def test_plot_reliability_refuses_inconsistent_bins(tmp_path):
    with pytest.raises(ValueError, match="edges"):
        plot_reliability({"edges": [0.0, 1.0], "count": [1, 2], "hit_rate": [0.0, 1.0]}, tmp_path / "x.png")
