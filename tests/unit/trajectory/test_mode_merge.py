"""model.trajectory.mode_merge: modes within r of each other become one by moment matching, the (B, M) layout and
every metric over its slots stay those of the kept modes, and a bundle serves only the kept ones."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from model.metrics import min_ade, mode_winner
from model.trajectory.bundle import load_bundle, make_random_bundle
from model.trajectory.calibration import calibrate_bundle
from model.trajectory.config import InferenceConfig, ModelConfig, get_variant
from model.trajectory.inference import finish_modes
from model.trajectory.mode_merge import leaders, merge_close_modes
from model.types import ModePrediction
from tests.unit.trajectory.conftest import SMALL, SyntheticSplit
from tests.unit.trajectory.test_serving import _scene


def _modes(xy: torch.Tensor, prob: torch.Tensor, seed: int = 0) -> ModePrediction:
    """ModePrediction of xy (B, M, T, 2) and weights (B, M), random SPD covariances and headings (float64)."""
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(*xy.shape[:3], 2, 2, generator=g, dtype=torch.float64) * 0.3
    cov = a @ a.transpose(-1, -2) + 0.01 * torch.eye(2, dtype=torch.float64)
    yaw = torch.rand(xy.shape[:3], generator=g, dtype=torch.float64) - 0.5
    return ModePrediction(xy, yaw, cov, prob / prob.sum(-1, keepdim=True), method="gmm")


def _clustered(b: int, seed: int) -> ModePrediction:
    """Six modes per sample, some of them copies of one another up to a few centimetres (a standing target's)."""
    g = torch.Generator().manual_seed(seed)
    xy = torch.randn(b, 6, 8, 2, generator=g, dtype=torch.float64) * 3
    xy[:, 3:] = xy[:, :1] + 0.03 * torch.randn(b, 3, 8, 2, generator=g, dtype=torch.float64)
    return _modes(xy, torch.rand(b, 6, generator=g, dtype=torch.float64) + 0.05, seed)


def test_radius_zero_is_the_prediction_itself_and_the_config_refuses_bad_radii():
    pred = _clustered(2, 0)
    assert merge_close_modes(pred, 0.0) is pred
    for bad in (-0.1, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="merge_radius_m"):
            InferenceConfig(merge_radius_m=bad)
    legacy = get_variant("tiny").to_dict()
    del legacy["inference"]["merge_radius_m"]  # a bundle written before the field existed
    assert ModelConfig.from_dict(legacy).inference.merge_radius_m == 0.0


def test_two_close_modes_merge_by_moment_matching_and_free_a_zero_weight_copy():
    xy = torch.zeros(1, 3, 4, 2, dtype=torch.float64)
    xy[0, 1] += 0.2  # within 0.5 m of mode 0 at every step
    xy[0, 2] += 5.0
    pred = _modes(xy, torch.tensor([[0.3, 0.5, 0.2]], dtype=torch.float64))
    out = merge_close_modes(pred, 0.5)
    assert out.prob.tolist() == [[pytest.approx(0.8), 0.2, 0.0]]
    w = torch.tensor([0.3, 0.5], dtype=torch.float64) / 0.8
    mean = w[0] * xy[0, 0] + w[1] * xy[0, 1]
    d = xy[0, :2] - mean
    cov = (w[:, None, None, None] * (pred.cov[0, :2] + d[..., :, None] * d[..., None, :])).sum(0)
    torch.testing.assert_close(out.xy[0, 0], mean)
    torch.testing.assert_close(out.cov[0, 0], cov)
    torch.testing.assert_close(out.xy[0, 1], xy[0, 2])
    torch.testing.assert_close(out.cov[0, 1], pred.cov[0, 2])
    torch.testing.assert_close(out.xy[0, 2], out.xy[0, 0])  # the freed slot shows the merged mode
    assert merge_close_modes(pred, 0.1).prob.tolist() == [[0.5, 0.3, 0.2]]  # 0.2 m apart: kept, sorted


def test_the_mixture_keeps_its_first_two_moments_at_every_step():
    pred = _clustered(16, 1)
    out = merge_close_modes(pred, 0.5)

    def moments(p: ModePrediction) -> tuple[torch.Tensor, torch.Tensor]:
        w = p.prob[..., None, None]
        mean = (w * p.xy).sum(1)
        second = (w[..., None] * (p.cov + p.xy[..., :, None] * p.xy[..., None, :])).sum(1)
        return mean, second

    for a, b in zip(moments(pred), moments(out), strict=True):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(out.prob.sum(1), torch.ones(16, dtype=torch.float64))


def test_metrics_over_the_slots_are_those_of_the_kept_modes_and_the_winner_is_kept():
    pred = _clustered(64, 2)
    out = merge_close_modes(pred, 0.25)
    gt = pred.xy[:, 4] + 0.01  # the truth beside one of the near-copies
    kept = out.prob > 0
    assert bool((kept.sum(1) < 6).all()) and bool(kept[:, 0].all())
    winner = mode_winner(out.xy, gt)
    assert bool(kept.gather(1, winner[:, None]).all())
    per_mode = (out.xy - gt[:, None]).norm(dim=-1).mean(-1).masked_fill(~kept, float("inf"))
    torch.testing.assert_close(min_ade(out.xy, gt), per_mode.min(1).values)
    assert bool((out.prob[:, :-1] >= out.prob[:, 1:]).all())  # decreasing weight: leaders first


def test_leaders_are_chosen_in_weight_order_without_chaining():
    xy = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    xy[0, 1, :, 0] += 0.4
    xy[0, 2, :, 0] += 0.8  # within 0.5 of mode 1 only, and mode 1 is not a leader
    assert leaders(xy, 0.5).tolist() == [[0, 0, 2]]


def test_the_output_stage_merges_before_it_tempers():
    pred = _clustered(8, 3)
    inference = InferenceConfig(method="gmm", merge_radius_m=0.25, weight_temperature=2.0)
    out = finish_modes(pred, inference)
    merged = merge_close_modes(pred, 0.25)
    expected = merged.prob.sqrt() / merged.prob.sqrt().sum(1, keepdim=True)
    torch.testing.assert_close(out.prob, expected)
    assert bool((out.prob[merged.prob == 0] == 0).all())


@pytest.mark.parametrize("variant", ["tiny", "tiny_gmm"])  # weights from k-means (float64) and a GMM head (float32)
def test_a_merging_bundle_serves_only_its_kept_modes_and_calibrates_on_them(tmp_path, variant):
    bundle = make_random_bundle(tmp_path / "b", variant)
    ds = SyntheticSplit(24, seed=5)
    summary = calibrate_bundle(bundle, ds, n=24, merge_radius_m=50.0)  # wide: an untrained model's modes all merge
    assert summary["merge_radius_m"] == 50.0 and summary["temperature"] > 0
    predictor = load_bundle(bundle)
    assert predictor.model.cfg.inference.merge_radius_m == 50.0
    pred = predictor.predict(ds.get_batch(np.arange(6)))
    assert pred.xy.shape[1] == predictor.model.cfg.inference.num_modes and bool((pred.prob[:, 1:] == 0).all())
    agents, lanes, futures = _scene()
    for out in (predictor.predict_scene(agents, ["car0", "car2"], lanes),
                predictor.predict_scene(agents, ["car0", "car2"], lanes, futures)):
        for modes in out:
            assert len(modes.prob) == 1 and modes.prob[0] == pytest.approx(1.0)
            assert modes.xy_m.shape == (1, SMALL.future_frames, 2) and modes.cov_m2.shape[0] == 1


def test_float32_weights_beside_float64_modes_merge_and_keep_their_dtype():
    pred = _clustered(4, 4)
    pred = dataclasses.replace(pred, prob=pred.prob.float())
    out = merge_close_modes(pred, 0.25)
    assert out.prob.dtype == torch.float32 and out.xy.dtype == torch.float64
    torch.testing.assert_close(out.prob.sum(1), torch.ones(4))
