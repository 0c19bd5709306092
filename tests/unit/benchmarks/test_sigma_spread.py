"""benchmarks.sigma_spread: the rule reads the selection figures only, the analysis restores the bundle's spread,
and bundles whose weights or mixture were fitted at one spread are refused."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from benchmarks.sigma_spread import analyse, chosen_spread, load, parse_args
from model.trajectory.bundle import load_bundle, make_random_bundle, save_bundle
from tests.unit.trajectory.conftest import SyntheticSplit


def test_the_rule_takes_the_lowest_selection_minade_and_the_training_spread_on_ties():
    assert chosen_spread({"0.0": {"minADE": 0.30}, "6.0": {"minADE": 0.29}, "7.0": {"minADE": 0.31}}) == 6.0
    assert chosen_spread({"0.0": {"minADE": 0.30}, "7.0": {"minADE": 0.30}}) == 0.0


def test_the_analysis_scores_each_spread_and_pairs_the_chosen_one_on_the_held_out_samples(tmp_path):
    torch.set_num_threads(1)
    predictor = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))  # sigma points, clusters
    out = analyse(predictor, SyntheticSplit(24, 6), SyntheticSplit(16, 7), [2.0, 4.0], resamples=20)
    assert set(out["selection"]) == {"0.0", "2.0", "4.0"}
    assert out["training_spread"] == pytest.approx(predictor.model.cfg.latent.dim ** 0.5)
    assert out["chosen_spread"] == chosen_spread(out["selection"])
    held = out["heldout"]
    assert held["samples"] == 16 and set(held["training"]) >= {"minADE", "minFDE", "miss", "nll_mix_3s"}
    if out["chosen_spread"] != 0.0:
        assert {"chosen", "minADE_diff", "minFDE_diff"} <= set(held)
    assert predictor.model.cfg.inference.sigma_spread == 0.0  # the bundle's predictor is left as it was
    assert out["selection"]["2.0"]["minADE"] != out["selection"]["4.0"]["minADE"]  # the spread reaches the modes


def test_tempered_random_and_cxp_bundles_are_refused_with_exit_2(tmp_path, capsys):
    tiny = load_bundle(make_random_bundle(tmp_path / "b", "tiny"))
    cfg = tiny.model.cfg
    tempered = save_bundle(tmp_path / "t", tiny.model,
                           cfg.replace(inference=dataclasses.replace(cfg.inference, weight_temperature=2.0)))
    for bundle, why in ((tempered, "tempered"), (make_random_bundle(tmp_path / "r", "tiny_cvae"), "randomly")):
        with pytest.raises(SystemExit) as exc:
            load(bundle, "sigma_spread")
        assert exc.value.code == 2 and why in capsys.readouterr().err


def test_bad_spreads_are_refused_and_quick_is_small():
    with pytest.raises(SystemExit):
        parse_args(["--bundles", "a=b", "--spreads", "-1"])
    args = parse_args(["--bundles", "a=b", "--quick"])
    assert args.selection_samples == 300 and args.spreads == [7.0] and args.name == "sigma_spread_quick"
