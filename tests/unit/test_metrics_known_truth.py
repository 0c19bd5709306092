"""Known-truth metrics (route recall, route-weight TV, true-distribution NLL) on hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch

from model.metrics import (
    merge_close_alternatives,
    mode_route,
    route_coverage,
    route_recall,
    route_weight_tv,
    route_weights,
    true_distribution_nll,
)

T = 30


def _line(offset_y: float = 0.0) -> torch.Tensor:
    t = torch.arange(1, T + 1, dtype=torch.float64)
    return torch.stack([t, torch.full_like(t, offset_y)], -1)  # (T, 2)


def _alternatives(prob=(0.7, 0.3, 0.0)):
    """Two routes 5 m apart (y = 0 and y = 5) and one padded slot."""
    alt_xy = torch.stack([_line(0.0), _line(5.0), torch.zeros(T, 2, dtype=torch.float64)]).unsqueeze(0)
    return alt_xy, torch.tensor([prob], dtype=torch.float64), torch.tensor([[True, True, False]])


def test_recall_and_weights_hand_case() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    pred = torch.stack([_line(1.0), _line(8.0)]).unsqueeze(0)  # mode 0 1 m off route 0, mode 1 3 m off route 1
    prob = torch.tensor([[0.5, 0.5]], dtype=torch.float64)
    covered, eligible = route_coverage(pred, alt_xy, alt_prob, alt_valid)
    assert eligible.tolist() == [[True, True, False]] and covered.tolist() == [[True, False, False]]
    assert route_recall(pred, alt_xy, alt_prob, alt_valid).item() == pytest.approx(0.5)
    assert route_recall(pred, alt_xy, alt_prob, alt_valid, fde_m=3.0).item() == pytest.approx(1.0)
    assert mode_route(pred, alt_xy, alt_valid).tolist() == [[0, 1]]
    assert route_weights(pred, prob, alt_xy, alt_valid).tolist() == [[0.5, 0.5, 0.0]]
    assert route_weight_tv(pred, prob, alt_xy, alt_prob, alt_valid).item() == pytest.approx(0.2)  # 0.5(0.2+0.2)


def test_unlikely_routes_are_not_required_and_perfect_prediction_scores_perfectly() -> None:
    alt_xy, _, alt_valid = _alternatives()
    alt_prob = torch.tensor([[0.95, 0.05, 0.0]], dtype=torch.float64)
    one_mode = _line(0.5).view(1, 1, T, 2)
    assert route_recall(one_mode, alt_xy, alt_prob, alt_valid).item() == pytest.approx(1.0)
    # both modes on route 0: all weight there, TV = |0.95 - 1| = 0.05
    tv = route_weight_tv(one_mode, torch.ones(1, 1, dtype=torch.float64), alt_xy, alt_prob, alt_valid)
    assert tv.item() == pytest.approx(0.05)
    perfect = alt_xy[:, :2]
    assert route_recall(perfect, alt_xy, alt_prob, alt_valid).item() == 1.0
    assert route_weight_tv(perfect, alt_prob[:, :2], alt_xy, alt_prob, alt_valid).item() == pytest.approx(0.0)


def test_non_finite_modes_cover_nothing_and_carry_no_weight() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    pred = torch.stack([_line(0.0), torch.full((T, 2), math.inf, dtype=torch.float64)]).unsqueeze(0)
    prob = torch.tensor([[0.4, 0.6]], dtype=torch.float64)
    assert route_recall(pred, alt_xy, alt_prob, alt_valid).item() == pytest.approx(0.5)
    assert route_weights(pred, prob, alt_xy, alt_valid).tolist() == [[1.0, 0.0, 0.0]]
    assert route_weight_tv(pred, prob, alt_xy, alt_prob, alt_valid).item() == pytest.approx(0.3)


def test_true_distribution_nll_hand_case() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    pred = _line(0.0).view(1, 1, T, 2)
    cov = torch.eye(2, dtype=torch.float64).expand(1, 1, T, 2, 2)
    prob = torch.ones(1, 1, dtype=torch.float64)
    # route 0 hit exactly: log(2 pi); route 1 is 5 m off: log(2 pi) + 25 / 2; weighted 0.7 / 0.3
    want = math.log(2 * math.pi) + 0.3 * 12.5
    got = true_distribution_nll(pred, cov, prob, alt_xy, alt_prob, alt_valid, T - 1)
    assert got.item() == pytest.approx(want)
    # a two-mode mixture on both routes with the true weights: per route -log(p_r N(0) + p_other N(5 m))
    both = alt_xy[:, :2]
    cov2 = torch.eye(2, dtype=torch.float64).expand(1, 2, T, 2, 2)
    got2 = true_distribution_nll(both, cov2, alt_prob[:, :2], alt_xy, alt_prob, alt_valid, T - 1).item()
    n0, n5 = 1 / (2 * math.pi), math.exp(-12.5) / (2 * math.pi)
    want2 = -0.7 * math.log(0.7 * n0 + 0.3 * n5) - 0.3 * math.log(0.3 * n0 + 0.7 * n5)
    assert got2 == pytest.approx(want2)


def test_close_alternatives_merge_into_the_more_likely_route() -> None:
    alt_xy = torch.stack([_line(0.0), _line(1.0), _line(6.0)]).unsqueeze(0)
    alt_prob = torch.tensor([[0.3, 0.5, 0.2]], dtype=torch.float64)
    prob, valid = merge_close_alternatives(alt_xy, alt_prob, torch.tensor([[True, True, True]]))
    assert valid.tolist() == [[False, True, True]]
    assert prob[0].tolist() == pytest.approx([0.0, 0.8, 0.2])
    prob, valid = merge_close_alternatives(alt_xy, alt_prob, torch.tensor([[True, True, True]]), tol_m=0.5)
    assert valid.tolist() == [[True, True, True]] and prob[0].tolist() == pytest.approx([0.3, 0.5, 0.2])


def test_bad_shapes_and_empty_alternatives_raise() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    pred = _line(0.0).view(1, 1, T, 2)
    with pytest.raises(ValueError, match="alt_xy"):
        route_recall(pred, alt_xy[:, :, :10], alt_prob, alt_valid)
    with pytest.raises(ValueError, match="no valid alternative"):
        route_recall(pred, alt_xy, alt_prob, torch.zeros(1, 3, dtype=torch.bool))
