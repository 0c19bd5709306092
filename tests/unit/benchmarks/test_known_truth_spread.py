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
