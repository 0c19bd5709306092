"""benchmarks.known_truth: the training budget per model when workers share the rows and CXP reuses +clusters."""

from __future__ import annotations

import pytest

from benchmarks.known_truth import main, parse_args, per_model_s, row_config


def test_each_trained_model_gets_its_share_of_the_workers_time():
    rows = ["cvae_k6", "cuae_clusters", "cxp_cuae_clusters"]  # two trained models: CXP reuses CUAE+clusters
    one = parse_args(["--budget-min", "10"])
    two = parse_args(["--budget-min", "10", "--workers", "2"])
    assert per_model_s(one, rows) == pytest.approx(300.0)
    assert per_model_s(two, rows) == pytest.approx(600.0)


def test_a_cxp_row_needs_its_clusters_row():
    with pytest.raises(SystemExit, match="cuae_clusters"):
        main(["--rows", "cxp_cuae_clusters", "--root", "/nonexistent/never-created"])


def test_epochs_are_rounds_drawn_from_the_whole_training_split():
    cfg, _ = row_config("cuae_k6", parse_args(["--train-samples", "4000"]))
    assert (cfg.train.max_samples, cfg.train.round_samples) == (0, 4000)
