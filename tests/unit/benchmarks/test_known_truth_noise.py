from __future__ import annotations

import numpy as np
import pytest

from benchmarks.known_truth_noise import oracle_cover, parse_args, revealed, route_entries, summarise


def test_oracle_cover_places_its_modes_where_most_redraws_lie():
    redrawn = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [10.0, 0.0]])  # three together, one far off
    assert oracle_cover(np.array([0.2, 0.0]), redrawn, 1, 2.0)
    assert not oracle_cover(np.array([10.0, 0.5]), redrawn, 1, 2.0)  # one mode goes to the crowd, not the outlier
    assert oracle_cover(np.array([10.0, 0.5]), redrawn, 2, 2.0)  # a second mode takes the outlier
    assert oracle_cover(np.array([10.0, 0.5]), redrawn, 9, 2.0)  # more modes than redraws: every redraw


def test_route_entries_keep_the_forked_routes_with_p_at_least_0_1():
    fut = {r: np.full((30, 5), float(i)) for i, r in enumerate(("left", "right", "straight"))}
    alt = {"routes": ["left", "right", "straight"], "prob": [0.05, 0.35, 0.6], "futures": fut,
           "redrawn": {"straight": np.zeros((4, 30, 5)), "left": np.ones((4, 30, 5)), "right": np.ones((4, 30, 5))}}
    entries = route_entries([alt])
    assert len(entries) == 2  # "left" (p 0.05) is left out
    truth, red, single = entries[0]
    np.testing.assert_array_equal(truth, [2.0, 2.0])
    assert red.shape == (4, 2) and single is False
    alt["redrawn"] = {"straight": alt["redrawn"]["straight"]}
    assert [e[2] for e in route_entries([alt])] == [True]


def test_summary_of_hand_cases():
    entries = [(np.zeros(2), np.array([[0.0, 1.0], [0.0, 3.0]]), True),
               (np.zeros(2), np.array([[0.0, 5.0], [0.0, 5.5]]), False)]
    s = summarise(entries, 2.0, ks=(1, 2))
    assert s["single_route"]["oracle_recall"] == {"1": 1.0, "2": 1.0} and s["multi_route"]["routes"] == 1
    assert "single_route" not in s["multi_route"]
    assert s["routes"] == 2 and s["redraws"] == 4
    assert s["share_beyond_radius"] == pytest.approx(0.75) and s["endpoint_shift_median_m"] == pytest.approx(4.0)
    assert s["oracle_recall"] == {"1": 0.5, "2": 0.5}
    assert summarise([], 2.0) == {"routes": 0}


def test_quick_and_bad_flags():
    assert parse_args(["--quick"]).scenarios == ["intersection"]
    for bad in (["--redraws", "0"], ["--scenarios", "highway"]):
        with pytest.raises(SystemExit) as e:
            parse_args(bad)
        assert e.value.code == 2


def test_revealed_counts_the_cars_driving_at_their_own_target_speed():
    def alt(v, v0):
        return {"hidden": {"speed_mps": v, "target_speed_mps": v0}}

    out = revealed([alt(10.0, 10.2), alt(8.0, 10.0), alt(0.0, 0.0), alt(5.0, 5.1)])  # the stopped car drops out
    assert out["cars"] == 3 and out["share_at_target_speed"] == pytest.approx(2 / 3)
    assert out["speed_gap_median"] == pytest.approx(0.2 / 10.2)
    assert revealed([alt(0.0, 0.0)]) == {"cars": 0}
    assert parse_args(["--redraw", "delta"]).redraw == "delta"
