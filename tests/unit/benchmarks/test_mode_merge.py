"""benchmarks.mode_merge: replaying collected modes scores what `cuae evaluate` scores on the bundle itself, and the
radius rule reads the selection figures only."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
import torch

from benchmarks.mode_merge import Replay, analyse, chosen_radius, gather_modes, markdown, parse_args
from model.trajectory.bundle import load_bundle, make_random_bundle
from model.trajectory.evaluate import evaluate_predictor
from tests.unit.trajectory.conftest import SyntheticSplit


def _collected(predictor, ds) -> dict[str, np.ndarray]:
    return gather_modes(predictor, ds, len(ds))


@pytest.fixture()
def tiny(tmp_path):
    return make_random_bundle(tmp_path / "b", "tiny")  # clusters: weighted modes


def test_the_replay_scores_what_evaluate_scores_on_the_bundle_at_any_radius(tiny):
    torch.set_num_threads(1)
    ds = SyntheticSplit(20, seed=4)
    predictor = load_bundle(tiny)
    arrays = _collected(predictor, ds)
    for radius in (0.0, 2.0):
        inference = dataclasses.replace(predictor.model.cfg.inference, merge_radius_m=radius)
        predictor.model.cfg = predictor.model.cfg.replace(inference=inference)
        direct = evaluate_predictor(predictor, ds, cxp_nll=False)["overall"]
        replay = Replay(arrays, inference)
        replayed = evaluate_predictor(replay, replay, cxp_nll=False)["overall"]
        for key in ("minADE", "minFDE", "miss", "nll_mix_3s", "brier", "ece_top"):
            assert replayed[key] == pytest.approx(direct[key], rel=1e-4, abs=1e-6), (radius, key)


def test_the_analysis_fits_a_temperature_per_radius_and_chooses_by_selection_minade(tiny):
    torch.set_num_threads(1)
    predictor = load_bundle(tiny)
    sel, val = _collected(predictor, SyntheticSplit(24, 6)), _collected(predictor, SyntheticSplit(16, 7))
    args = argparse.Namespace(radii=[0.5, 1e6], resamples=20, seed=0)
    stands = (np.arange(24) % 4 == 0, np.arange(16) % 4 == 0)
    out = analyse(tiny, sel, val, stands, args)
    assert set(out["radii"]) == {"0.0", "0.5", "1000000.0"}
    one = out["radii"]["1000000.0"]["heldout"]
    assert one["modes_kept"] == 1.0 and one["ece_top"] == pytest.approx(0.0)  # one mode: always the winner
    assert out["radii"]["0.0"]["heldout"]["minADE_vs_unmerged"]["diff"] == 0.0
    assert out["chosen_radius_m"] == chosen_radius(out["radii"])
    assert markdown({"command": "c", "bundles": {"t": out}}).count("| t |") == 3  # one row per radius


def test_the_rule_takes_the_widest_radius_within_one_percent_of_unmerged_selection_minade():
    def row(sel_minade: float, heldout_minade: float) -> dict:
        return {"selection": {"minADE": sel_minade}, "heldout": {"minADE": heldout_minade}}

    radii = {"0.0": row(0.300, 0.9), "0.25": row(0.301, 0.1), "0.5": row(0.303, 0.1), "1.0": row(0.310, 0.1)}
    assert chosen_radius(radii) == 0.5  # 0.303 <= 0.303; held-out figures never enter
    assert chosen_radius({"0.0": row(0.3, 0.3)}) == 0.0


def test_bad_radii_are_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        parse_args(["--bundles", "a=b", "--radii", "-1"])
    assert exc.value.code == 2 and "--radii" in capsys.readouterr().err
