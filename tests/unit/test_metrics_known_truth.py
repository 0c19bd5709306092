"""Known-truth metrics (route recall, route-weight TV, true-distribution NLL) on hand-computed cases."""

from __future__ import annotations

import math

import pytest
import torch

from model.metrics import (
    flatten_rollouts,
    merge_close_alternatives,
    mode_route,
    rollout_coverage,
    route_coverage,
    route_miss_causes,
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


def test_a_missed_route_gets_one_cause_off_route_behind_ahead_or_lateral() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    alt_xy, alt_prob, alt_valid = alt_xy.repeat(2, 1, 1, 1), alt_prob.repeat(2, 1), alt_valid.repeat(2, 1)
    slow, fast = _line(0.0) * torch.tensor([0.9, 1.0]), _line(0.0) * torch.tensor([1.1, 1.0])  # ends 3 m short / long
    pred = torch.stack([torch.stack([slow, _line(2.6)]),  # route 0 too slow; route 1's own mode 2.4 m beside it
                        torch.stack([fast, fast])])  # route 0 too fast; no mode on route 1
    causes = route_miss_causes(pred, alt_xy, alt_prob, alt_valid)
    assert causes["behind"].tolist() == [[True, False, False], [False, False, False]]
    assert causes["ahead"].tolist() == [[False, False, False], [True, False, False]]
    assert causes["lateral"].tolist() == [[False, True, False], [False, False, False]]
    assert causes["off_route"].tolist() == [[False, False, False], [False, True, False]]
    assert causes["along_m"][:, 0].tolist() == pytest.approx([-3.0, 3.0])
    assert causes["cross_m"][0, 1].item() == pytest.approx(2.4) and causes["cross_m"][0, 0].item() == pytest.approx(0.0)
    assert math.isnan(causes["along_m"][1, 1].item())  # off route: no own mode to measure
    covered, eligible = route_coverage(pred, alt_xy, alt_prob, alt_valid)
    misses = sum(causes[c].to(torch.int64) for c in ("off_route", "behind", "ahead", "lateral"))
    assert torch.equal(misses.bool(), eligible & ~covered) and int(misses.max()) == 1  # a partition of the misses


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


def _rollouts(alt_xy: torch.Tensor, along_m: tuple[float, ...]) -> torch.Tensor:
    """(1, R, N, T, 2): each route's future shifted along the road by each offset (faster or slower: its
    hidden-behaviour spread)."""
    shifts = torch.tensor([[d, 0.0] for d in along_m], dtype=torch.float64)  # (N, 2)
    return alt_xy.unsqueeze(2) + shifts[None, None, :, None, :]


def test_rollout_recall_counts_the_share_of_each_routes_rollouts_a_mode_reaches() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    rollouts = _rollouts(alt_xy, (0.0, 1.5, 3.0, -3.0))  # 0, 1.5, 3 and 3 m from y_r
    pred = torch.stack([_line(0.0), _line(5.0)]).unsqueeze(0)  # one mode on each route's one rollout
    covered, eligible = rollout_coverage(pred, rollouts, alt_prob, alt_valid)
    assert eligible.tolist() == [[True, True, False]]
    assert covered.tolist() == [pytest.approx([0.5, 0.5, 0.0])]  # 0 and 1.5 m reached, 3 m not (padding: 0)
    # with one rollout per route it is the route recall
    single, el1 = rollout_coverage(pred, alt_xy.unsqueeze(2), alt_prob, alt_valid)
    plain, el2 = route_coverage(pred, alt_xy, alt_prob, alt_valid)
    assert single.bool().tolist() == plain.tolist() and el1.tolist() == el2.tolist()
    with pytest.raises(ValueError, match="alt_prob and alt_valid"):
        rollout_coverage(pred, rollouts, alt_prob[:, :2], alt_valid)


def test_flattened_rollouts_share_their_routes_probability() -> None:
    alt_xy, alt_prob, alt_valid = _alternatives()
    rollouts = _rollouts(alt_xy, (0.0, 1.0))
    xy, p, valid = flatten_rollouts(rollouts, alt_prob, alt_valid)
    assert xy.shape == (1, 6, T, 2) and valid.tolist() == [[True, True, True, True, False, False]]
    assert p.tolist() == [pytest.approx([0.35, 0.35, 0.15, 0.15, 0.0, 0.0])]
    torch.testing.assert_close(xy[0, 3], _line(5.0) + torch.tensor([1.0, 0.0], dtype=torch.float64))
    # the rollout NLL of identical rollouts is the one-rollout true NLL
    pred, cov = alt_xy[:, :2], torch.eye(2, dtype=torch.float64).expand(1, 2, T, 2, 2)
    prob = torch.tensor([[0.7, 0.3]], dtype=torch.float64)
    same = flatten_rollouts(_rollouts(alt_xy, (0.0, 0.0)), alt_prob, alt_valid)
    torch.testing.assert_close(true_distribution_nll(pred, cov, prob, *same, T - 1),
                               true_distribution_nll(pred, cov, prob, alt_xy, alt_prob, alt_valid, T - 1))
