"""Known-truth scoring (model.trajectory.known_truth) on a hand-made two-route dataset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.data.batch import SampleConfig, TrajectoryBatch, empty_arrays
from model.trajectory.known_truth import (
    PerfectRoutePredictor,
    RedrawOraclePredictor,
    alternatives_tensors,
    evaluate_known_truth,
)
from model.types import ModePrediction

F = 30


class _TwoRoutes:
    """Sample 0: straight (p 0.6) or left, 6 m apart at 3 s, observed straight. Sample 1: straight only."""

    def __init__(self):
        t = 0.1 * np.arange(1, F + 1)
        straight = np.stack([10 * t, 0 * t], -1)
        left = np.stack([10 * t, 2 * t**2 / 3], -1)  # 6 m to the left at 3 s
        self.alt = {"alt_xy": np.zeros((2, 3, F, 2), np.float32), "alt_prob": np.zeros((2, 3), np.float32),
                    "alt_valid": np.zeros((2, 3), bool), "alt_observed": np.zeros((2, 3), bool),
                    "alt_route": np.full((2, 3), "", dtype="U8")}
        self.alt["alt_xy"][0, 0], self.alt["alt_xy"][0, 1], self.alt["alt_xy"][1, 0] = straight, left, straight
        self.alt["alt_prob"][0, :2], self.alt["alt_prob"][1, 0] = (0.6, 0.4), 1.0
        self.alt["alt_valid"][0, :2], self.alt["alt_valid"][1, 0] = True, True
        arrays = empty_arrays(SampleConfig(), 2)
        arrays["fut_xy"][:] = straight
        arrays["fut_mask"][:] = True
        self.arrays = arrays
        self.scenarios = np.asarray(["Sim_Intersection", "Sim_Merge"], dtype=object)

    def get_batch(self, idx):
        arrays = {k: v[idx] for k, v in self.arrays.items()}
        return TrajectoryBatch.from_numpy(arrays, {"scenario": self.scenarios[idx].tolist()})

    def get_alternatives(self, idx):
        return {k: v[idx] for k, v in self.alt.items()}


def test_perfect_route_classifier_is_the_ceiling():
    ds = _TwoRoutes()
    res = evaluate_known_truth(PerfectRoutePredictor().predict_with, ds, np.arange(2))
    assert res["route_recall"] == 1.0 and res["weight_tv"] == pytest.approx(0.0)
    assert res["minADE"] == pytest.approx(0.0, abs=1e-6) and res["multimodal"]["count"] == 1
    assert set(res["per_scenario"]) == {"Sim_Intersection", "Sim_Merge"}


def test_a_single_straight_mode_misses_the_left_route():
    ds = _TwoRoutes()

    def straight_only(batch, _alt):
        B = batch.fut_xy.shape[0]
        cov = torch.eye(2, dtype=torch.float64).expand(B, 1, F, 2, 2)
        return ModePrediction(batch.fut_xy.double()[:, None], torch.zeros(B, 1, F, dtype=torch.float64), cov,
                              torch.ones(B, 1, dtype=torch.float64))

    res = evaluate_known_truth(straight_only, ds, np.arange(2))
    assert res["route_recall"] == pytest.approx(2 / 3)  # straight twice, left missed
    assert res["weight_tv"] == pytest.approx(0.2)  # sample 0: 0.4, sample 1: 0
    assert res["multimodal"]["route_recall"] == pytest.approx(0.5)
    assert res["multimodal"]["weight_tv"] == pytest.approx(0.4)
    by_p = res["recall_by_route_prob"]  # left (p 0.4) missed; straight (p 0.6, and 1.0) covered
    assert by_p["p in [0.3, 0.6)"] == {"routes": 1, "route_recall": 0.0}
    assert by_p["p in [0.6, 1]"] == {"routes": 2, "route_recall": 1.0}
    assert by_p["p in [0.1, 0.3)"] == {"routes": 0, "route_recall": None}
    misses = res["misses"]  # the left route has no mode of its own
    assert misses["count"] == {"off_route": 1, "behind": 0, "ahead": 0, "lateral": 0}
    assert misses["share"]["off_route"] == pytest.approx(1 / 3) and misses["lengthwise_mean_along_m"] is None


def test_a_mode_on_the_route_but_too_slow_is_a_miss_behind():
    ds = _TwoRoutes()

    def slow_straight(batch, _alt):
        B = batch.fut_xy.shape[0]
        cov = torch.eye(2, dtype=torch.float64).expand(B, 1, F, 2, 2)
        return ModePrediction(0.9 * batch.fut_xy.double()[:, None], torch.zeros(B, 1, F, dtype=torch.float64), cov,
                              torch.ones(B, 1, dtype=torch.float64))

    res = evaluate_known_truth(slow_straight, ds, np.arange(2))  # 27 m instead of 30 m at 3 s: 3 m behind
    assert res["route_recall"] == 0.0
    assert res["misses"]["count"] == {"off_route": 1, "behind": 2, "ahead": 0, "lateral": 0}
    assert res["misses"]["lengthwise_mean_along_m"] == pytest.approx(3.0, abs=1e-5)
    assert res["multimodal"]["misses"]["count"]["behind"] == 1


def test_close_routes_are_merged_before_scoring():
    ds = _TwoRoutes()
    ds.alt["alt_xy"][0, 1] = ds.alt["alt_xy"][0, 0] + np.asarray([0.0, 1.0], np.float32)  # only 1 m apart
    alt = alternatives_tensors(ds.get_alternatives(np.arange(2)))
    assert alt["alt_valid"][0].tolist() == [True, False, False]
    assert alt["alt_prob"][0, 0].item() == pytest.approx(1.0)


def test_redrawn_rollouts_are_scored_beside_the_one_rollout():
    ds = _TwoRoutes()
    res = evaluate_known_truth(PerfectRoutePredictor().predict_with, ds, np.arange(2))
    assert "rollout_recall" not in res and "covered_rollouts" not in res["per_sample"]
    # two rollouts per route: the recorded one, and one 3 m further along (a higher target speed)
    redrawn = np.repeat(ds.alt["alt_xy"][:, :, None], 2, axis=2)
    redrawn[:, :, 1, :, 0] += 3.0 * np.linspace(0.1, 1.0, F, dtype=np.float32)
    ds.alt["alt_redrawn_xy"] = redrawn
    res = evaluate_known_truth(PerfectRoutePredictor().predict_with, ds, np.arange(2))
    assert res["route_recall"] == 1.0 and res["rollout_recall"] == pytest.approx(0.5)  # the 3-m rollouts missed
    assert res["multimodal"]["rollout_recall"] == pytest.approx(0.5)
    assert res["true_nll_rollouts"] > res["true_nll"]
    assert res["per_sample"]["covered_rollouts"] == [1.0, 0.5]  # routes reached: 0.5 + 0.5, and 0.5


def test_the_redraw_oracle_takes_each_routes_redrawn_rollouts_as_its_modes():
    ds = _TwoRoutes()
    with pytest.raises(ValueError, match="redrawn rollouts"):
        evaluate_known_truth(RedrawOraclePredictor().predict_with, ds, np.arange(2))
    # two redraws per route, 3 m and 1.5 m further along than the recorded rollout
    redrawn = np.repeat(ds.alt["alt_xy"][:, :, None], 2, axis=2)
    redrawn[:, :, 0, :, 0] += 3.0 * np.linspace(0.1, 1.0, F, dtype=np.float32)
    redrawn[:, :, 1, :, 0] += 1.5 * np.linspace(0.1, 1.0, F, dtype=np.float32)
    ds.alt["alt_redrawn_xy"] = redrawn
    alt = alternatives_tensors(ds.get_alternatives(np.arange(2)))
    pred = RedrawOraclePredictor().predict_with(ds.get_batch(np.arange(2)), alt)
    assert pred.xy.shape == (2, 6, F, 2) and pred.method == "redraw_oracle"
    assert pred.prob[0].tolist() == pytest.approx([0.3, 0.3, 0.2, 0.2, 0.0, 0.0])  # p_r / N; the padded route none
    assert not torch.isfinite(pred.xy[1, 2:]).any()  # sample 1 has one route
    res = evaluate_known_truth(RedrawOraclePredictor().predict_with, ds, np.arange(2))
    assert res["route_recall"] == 1.0 and res["rollout_recall"] == 1.0  # the 1.5-m redraws reach every route
    redrawn[:, :, 1, :, 0] += 1.5 * np.linspace(0.1, 1.0, F, dtype=np.float32)  # now both 3 m along
    res = evaluate_known_truth(RedrawOraclePredictor().predict_with, ds, np.arange(2))
    assert res["route_recall"] == 0.0 and res["misses"]["count"]["ahead"] == 3
