"""Trajectory metrics on hand-computed cases (model/metrics.py)."""

from __future__ import annotations

import math

import pytest
import torch

from model.metrics import (
    NLL_STEPS,
    ade,
    last_valid_state,
    min_ade,
    min_fde,
    miss,
    miss_threshold_lon_m,
    mixture_nll,
    mixture_nll_weighted_average,
    trajectory_metrics,
    winner_nll,
)

T = 30


def _straight(offset_x: float = 0.0, offset_y: float = 0.0) -> torch.Tensor:
    t = torch.arange(1, T + 1, dtype=torch.float64)
    return torch.stack([t + offset_x, torch.full_like(t, offset_y)], -1)  # (T, 2)


def test_ade_fde_hand_computed() -> None:
    gt = _straight().unsqueeze(0)  # (1, T, 2)
    pred = torch.stack([_straight(0.0, 1.0), _straight(3.0, 4.0)]).unsqueeze(0)  # (1, 2, T, 2)
    assert torch.allclose(ade(pred, gt), torch.tensor([[1.0, 5.0]], dtype=torch.float64))
    assert min_ade(pred, gt).item() == pytest.approx(1.0)
    assert min_fde(pred, gt).item() == pytest.approx(1.0)
    # error growing linearly: ADE = mean(0.1..3.0) = 1.55, FDE = 3.0
    ramp = gt.clone().unsqueeze(1)
    ramp[..., 1] = torch.arange(1, T + 1, dtype=torch.float64) / 10
    assert min_ade(ramp, gt).item() == pytest.approx(1.55)
    assert min_fde(ramp, gt).item() == pytest.approx(3.0)
    assert bool((min_ade(pred, gt) <= ade(pred, gt)).all())


def test_masks_and_infinite_modes() -> None:
    gt = _straight().unsqueeze(0)
    pred = torch.stack([_straight(0.0, 2.0), torch.full((T, 2), math.inf, dtype=torch.float64)]).unsqueeze(0)
    pred[0, 0, 10:, 1] = 100.0  # bad after step 10, masked
    mask = torch.zeros(1, T, dtype=torch.bool)
    mask[0, :10] = True
    assert min_ade(pred, gt, mask).item() == pytest.approx(2.0)
    assert min_fde(pred, gt, mask).item() == pytest.approx(2.0)  # last valid step 9
    assert math.isinf(ade(pred, gt)[0, 1].item())


def test_miss_threshold_and_frame() -> None:
    v = torch.tensor([0.0, 1.4, 6.2, 11.0, 20.0])
    assert torch.allclose(miss_threshold_lon_m(v), torch.tensor([1.0, 1.0, 1.5, 2.0, 2.0]))
    gt = _straight().unsqueeze(0).repeat(4, 1, 1)
    yaw = torch.tensor([0.0, 0.0, math.pi / 2, 0.0], dtype=torch.float64)
    speed = torch.tensor([6.2, 6.2, 6.2, 0.5], dtype=torch.float64)
    pred = gt.clone().unsqueeze(1)  # (4, 1, T, 2)
    pred[0, 0, -1, 0] += 1.4  # longitudinal 1.4 < 1.5: hit
    pred[1, 0, -1, 1] += 1.2  # lateral 1.2 > 1: miss
    pred[2, 0, -1, 0] += 1.2  # yaw 90 deg: x error is lateral: miss
    pred[3, 0, -1, 0] += 1.2  # slow: threshold 1 m: miss
    assert miss(pred, gt, yaw, speed).tolist() == [False, True, True, True]
    # a case misses only if all modes miss
    two = torch.cat([pred[1:2], gt[1:2].unsqueeze(1)], dim=1)
    assert miss(two, gt[1:2], yaw[1:2], speed[1:2]).tolist() == [False]


def test_last_valid_state_skips_masked_steps() -> None:
    """Yaw and speed of the miss thresholds come from the last VALID step (issue 9, 3.5)."""
    gt = torch.zeros(3, 5, 2, dtype=torch.float64)
    gt[:, :, 0] = torch.tensor([1.0, 2.0, 3.0, 4.0, 99.0])  # 10 m/s at dt 0.1; step 4 is garbage
    yaw = torch.tensor([0.1, 0.2, 0.3, 0.4, 2.5], dtype=torch.float64).expand(3, 5)
    mask = torch.tensor([[True] * 5, [True] * 4 + [False], [True, False, True, False, False]])
    y, v = last_valid_state(gt, yaw, mask, 0.1)
    assert torch.allclose(y, torch.tensor([2.5, 0.4, 0.3], dtype=torch.float64))
    # row 0: (99 - 4) / 0.1; row 1: (4 - 3) / 0.1; row 2: (3 - 1) / (0.1 * 2) across the masked step 1
    assert torch.allclose(v, torch.tensor([950.0, 10.0, 10.0], dtype=torch.float64))
    one = torch.tensor([[True, False, False, False, False]])
    assert torch.allclose(last_valid_state(gt[:1], yaw[:1], one, 0.1)[1], torch.tensor([10.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="dt_s"):
        last_valid_state(gt, yaw, mask, 0.0)


def test_miss_with_a_masked_last_step_uses_the_last_valid_speed_and_yaw() -> None:
    """Masked final step: the threshold must follow the valid speed (10 m/s -> 1.896 m), not the garbage one."""
    T5 = 5
    gt = torch.zeros(1, T5, 2, dtype=torch.float64)
    gt[0, :, 0] = torch.tensor([1.0, 2.0, 3.0, 4.0, 4.05])  # masked last step: 0.5 m/s, heading garbage
    yaw = torch.tensor([[0.0, 0.0, 0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    mask = torch.tensor([[True, True, True, True, False]])
    pred = gt.clone().unsqueeze(1)
    pred[0, 0, 3, 0] += 1.5  # longitudinal 1.5 m at the last valid step (index 3)
    y, v = last_valid_state(gt, yaw, mask, 0.1)
    assert miss(pred, gt, y, v, mask).tolist() == [False]  # thr(10 m/s) = 1.896 > 1.5
    # what index -1 gave: 0.5 m/s (threshold 1 m) and a 90 degree yaw (the error becomes lateral): a miss
    v_bad = torch.linalg.vector_norm(gt[:, -1] - gt[:, -2], dim=-1) / 0.1
    assert miss(pred, gt, yaw[:, -1], v_bad, mask).tolist() == [True]


def test_nll_hand_computed() -> None:
    gt = torch.zeros(1, T, 2, dtype=torch.float64)
    pred = torch.zeros(1, 2, T, 2, dtype=torch.float64)
    pred[0, 1, :, 0] = 2.0  # second mode 2 m off in x
    cov = torch.eye(2, dtype=torch.float64).expand(1, 2, T, 2, 2).clone()
    cov[0, 1] *= 4.0
    nll0 = math.log(2 * math.pi)  # exact hit, unit covariance
    nll1 = 0.5 * (4.0 / 4.0) + math.log(2 * math.pi * 4.0)
    assert winner_nll(pred, cov, gt, 9).item() == pytest.approx(nll0)
    assert winner_nll(pred, cov, gt, 9, winner="min_nll").item() == pytest.approx(nll0)
    prob = torch.tensor([[0.25, 0.75]], dtype=torch.float64)
    want = -math.log(0.25 * math.exp(-nll0) + 0.75 * math.exp(-nll1))
    assert mixture_nll(pred, cov, prob, gt, 19).item() == pytest.approx(want)
    assert mixture_nll_weighted_average(pred, cov, prob, gt, 19).item() == pytest.approx(0.25 * nll0 + 0.75 * nll1)
    # correlated covariance against torch.distributions
    c = torch.tensor([[2.0, 0.8], [0.8, 1.0]], dtype=torch.float64)
    cov2 = c.expand(1, 1, T, 2, 2)
    p2 = torch.full((1, 1, T, 2), 0.3, dtype=torch.float64)
    ref = -torch.distributions.MultivariateNormal(p2[0, 0, 29], c).log_prob(gt[0, 29])
    assert winner_nll(p2, cov2, gt, 29).item() == pytest.approx(ref.item())


def test_trajectory_metrics_keys_and_mixture_bounds(gen: torch.Generator) -> None:
    B, M = 5, 6
    gt = torch.randn(B, T, 2, generator=gen).cumsum(1)
    pred = gt.unsqueeze(1) + torch.randn(B, M, T, 2, generator=gen)
    cov = torch.eye(2).expand(B, M, T, 2, 2) * 0.5
    prob = torch.softmax(torch.randn(B, M, generator=gen), -1)
    out = trajectory_metrics(pred, cov, prob, gt, torch.zeros(B), torch.ones(B))
    assert set(out) == {"minADE", "minFDE", "miss"} | {f"nll_{k}_{s}" for k in ("mix", "win") for s in NLL_STEPS}
    for v in out.values():
        assert v.shape == (B,) and bool(torch.isfinite(v).all())
    nll_min = winner_nll(pred, cov, gt, 19, winner="min_nll")
    assert bool((out["nll_mix_2s"] >= nll_min - 1e-5).all())  # sum_m p_m exp(-nll_m) <= exp(-min nll)
    assert bool((out["nll_mix_2s"] <= mixture_nll_weighted_average(pred, cov, prob, gt, 19) + 1e-5).all())


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match="gt"):
        min_ade(torch.zeros(2, 3, T, 2), torch.zeros(2, T - 1, 2))
    with pytest.raises(ValueError, match="cov"):
        winner_nll(torch.zeros(1, 2, T, 2), torch.zeros(1, 2, T, 2), torch.zeros(1, T, 2), 9)
    with pytest.raises(ValueError, match="prob"):
        cov = torch.eye(2).expand(1, 2, T, 2, 2)
        mixture_nll(torch.zeros(1, 2, T, 2), cov, torch.ones(1, 3), torch.zeros(1, T, 2), 9)


def test_top_mode_terms_by_hand() -> None:
    from model.metrics import top_mode_terms

    gt = _straight().unsqueeze(0).repeat(2, 1, 1)
    pred = torch.stack([gt + 3.0, gt, gt + 1.0], 1)  # mode 1 is the min-ADE winner in both rows
    prob = torch.tensor([[0.2, 0.5, 0.3], [0.6, 0.3, 0.1]], dtype=torch.float64)
    t = top_mode_terms(pred, prob, gt)
    assert torch.allclose(t["top_prob"], torch.tensor([0.5, 0.6], dtype=torch.float64))
    assert t["top_hit"].tolist() == [1.0, 0.0]
    brier = [0.04 + 0.25 + 0.09, 0.36 + 0.49 + 0.01]
    assert torch.allclose(t["brier"], torch.tensor(brier, dtype=torch.float64))
    assert t["uniform"].tolist() == [0.0, 0.0]
    flat = torch.full((2, 3), 1 / 3, dtype=torch.float64)
    assert top_mode_terms(pred, flat, gt)["uniform"].tolist() == [1.0, 1.0]


def test_top_mode_ece_and_bins_by_hand() -> None:
    import numpy as np

    from model.metrics import calibration_bins, top_mode_ece

    p = np.array([0.95, 0.95, 0.95, 0.95, 0.55, 0.55])
    hit = np.array([1.0, 1.0, 1.0, 0.0, 1.0, 0.0])
    # bin [0.9, 1]: 4/6 of the cases, |0.95 - 0.75| = 0.2; bin [0.5, 0.6): 2/6, |0.55 - 0.5| = 0.05
    assert math.isclose(top_mode_ece(p, hit), 4 / 6 * 0.2 + 2 / 6 * 0.05, rel_tol=1e-12)
    b = calibration_bins(p, hit)
    assert b["count"][9] == 4 and b["count"][5] == 2 and sum(b["count"]) == 6
    assert b["hit_rate"][9] == 0.75 and b["mean_p"][0] is None
    assert top_mode_ece(np.zeros(0), np.zeros(0)) is None
    # perfectly calibrated: p 0.25 with 1 hit in 4
    assert top_mode_ece(np.full(4, 0.25), np.array([1.0, 0, 0, 0])) == 0.0
