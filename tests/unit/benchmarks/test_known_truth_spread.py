"""benchmarks.known_truth_spread: the rule reads the validation figures only, the analysis scores each spread and
restores the bundle's, and a validation root of the run's own seed or a root without a cache is refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from benchmarks.known_truth_spread import analyse, chosen_spread, main, parse_args
from model.trajectory.bundle import load_bundle, make_random_bundle
from tests.unit.trajectory.conftest import SyntheticSplit


class KnownSplit(SyntheticSplit):
    """Synthetic samples with two true routes each: the observed future (p 0.7) and one bending off it (p 0.3)."""

    def __init__(self, n: int, seed: int) -> None:
        super().__init__(n, seed)
        fut = self.b.fut_xy.double().numpy()
        bend = fut.copy()
        bend[..., 1] += np.linspace(0.0, 4.0, fut.shape[1])  # 4 m to the side at the horizon
        self.alt = {"alt_xy": np.stack([fut, bend], 1), "alt_prob": np.tile([0.7, 0.3], (n, 1)),
                    "alt_valid": np.ones((n, 2), bool)}

    def get_alternatives(self, idx):
        return {k: v[np.asarray(idx)] for k, v in self.alt.items()}


def test_the_rule_takes_the_highest_validation_recall_and_the_training_spread_on_ties():
    assert chosen_spread({"0.0": {"route_recall": 0.8}, "7.0": {"route_recall": 0.85},
                          "9.0": {"route_recall": 0.85}, "8.0": {"route_recall": 0.81}}) == 7.0
    assert chosen_spread({"0.0": {"route_recall": 0.8}, "7.0": {"route_recall": 0.8}}) == 0.0


def test_the_analysis_scores_each_spread_and_pairs_the_chosen_one_on_the_test_samples(tmp_path):
    torch.set_num_threads(1)
    predictor = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))  # sigma points
    val, test = KnownSplit(12, 3), KnownSplit(10, 4)
    out = analyse(predictor, (val, np.arange(12)), (test, np.arange(10)), [2.0, 20.0])
    assert set(out["validation"]) == {"0.0", "2.0", "20.0"}
    assert out["training_spread"] == pytest.approx(predictor.model.cfg.latent.dim ** 0.5)
    assert out["chosen_spread"] == chosen_spread(out["validation"])
    assert out["test"]["samples"] == 10 and {"route_recall", "weight_tv", "true_nll", "misses"} <= set(
        out["test"]["training"])
    if out["chosen_spread"] != 0.0:
        assert set(out["test"]["chosen_minus_training"]) >= {"route_recall", "weight_tv", "true_nll"}
    assert predictor.model.cfg.inference.sigma_spread == 0.0  # the bundle's predictor is left as it was
    assert out["validation"]["2.0"]["true_nll"] != out["validation"]["20.0"]["true_nll"]  # the spread reaches it


def test_a_validation_root_of_the_runs_own_seed_or_without_a_cache_is_refused(tmp_path, capsys):
    for name in ("run", "val"):
        (tmp_path / name / "data").mkdir(parents=True)
        (tmp_path / name / "data" / "simulate.json").write_text(json.dumps({"seed": 12}))
    with pytest.raises(SystemExit) as exc:
        main(["--root", str(tmp_path / "run"), "--validate-on", str(tmp_path / "val")])
    assert exc.value.code == 2 and "own seed 12" in capsys.readouterr().err
    (tmp_path / "val" / "data" / "simulate.json").write_text(json.dumps({"seed": 13}))
    with pytest.raises(SystemExit) as exc:
        main(["--root", str(tmp_path / "run"), "--validate-on", str(tmp_path / "val")])
    assert exc.value.code == 2 and "no trained bundle" in capsys.readouterr().err


def test_bad_spreads_are_refused_and_quick_is_small():
    with pytest.raises(SystemExit):
        parse_args(["--root", "r", "--validate-on", "v", "--spreads", "-1"])
    args = parse_args(["--root", "r", "--validate-on", "v", "--quick"])
    assert args.samples == 60 and args.spreads == [7.0] and args.name == "known_truth_spread_quick"


def test_the_report_bolds_the_chosen_spread_and_splits_the_test_recall_by_scenario_and_band():
    from benchmarks.known_truth_spread import markdown

    def figures(recall):
        return {"route_recall": recall, "multimodal_recall": 0.5, "weight_tv": 0.03, "true_nll": 4.0, "minFDE": 0.6,
                "misses": {"count": {"off_route": 1, "behind": 2, "ahead": 3, "lateral": 4}},
                "per_scenario_recall": {"Sim_Merge": recall}, "recall_by_route_prob": {
                    "p in [0.6, 1]": {"routes": 10, "route_recall": recall}}}

    result = {"command": "c", "root": "R", "validate_on": "V", "rows": {"cuae_k65": {
        "bundle": "B", "training_spread": 5.657, "chosen_spread": 7.0,
        "validation": {"0.0": figures(0.8), "7.0": figures(0.9)},
        "test": {"samples": 5, "training": figures(0.7), "chosen": figures(0.75), "chosen_minus_training": {
            "route_recall": {"diff": 0.05, "ci95": [0.01, 0.09], "better": True}}}}}}
    text = markdown(result)
    assert "| **7.00** | 0.900 |" in text and "| 5.66 (training) | 0.800 |" in text
    assert "Merge 0.700 -> 0.750" in text and "p in [0.6, 1] (10 routes) 0.700 -> 0.750" in text
    assert "route_recall chosen - training: +0.0500 [+0.0100, +0.0900] (better)" in text
    assert "| 1 / 2 / 3 / 4 |" in text


def test_the_default_grid_is_the_committed_runs():
    import benchmarks.known_truth_spread as kts

    assert parse_args(["--root", "r", "--validate-on", "v"]).spreads == [6.0, 6.5, 7.0, 8.0, 9.0, 10.0, 12.0, 14.0,
                                                                         16.0] == list(kts.GRID)


def test_a_tempered_bundle_is_refused_naming_its_row(tmp_path, capsys):
    import dataclasses

    from model.trajectory.bundle import save_bundle

    tiny = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))
    cfg = tiny.model.cfg
    save_bundle(tmp_path / "run" / "runs" / "cuae_k65" / "bundle", tiny.model,
                cfg.replace(inference=dataclasses.replace(cfg.inference, weight_temperature=2.0)))
    with pytest.raises(SystemExit) as exc:
        main(["--root", str(tmp_path / "run"), "--validate-on", str(tmp_path / "val")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--rows cuae_k65:" in err and "tempered" in err
