"""benchmarks.verdicts: one rule for "A is better than B", per set of weights and over seeds."""

from __future__ import annotations

import math

from benchmarks.verdicts import HOLDS, OPPOSITE, UNRESOLVED, fmt, over_seeds, verdict


def test_an_interval_below_zero_holds_above_zero_is_the_opposite_and_across_zero_is_unresolved():
    assert verdict([-0.03, -0.01]) == HOLDS == "holds"
    assert verdict([0.01, 0.02]) == OPPOSITE
    assert verdict([-0.01, 0.01]) == UNRESOLVED
    assert verdict([-0.01, 0.0]) == UNRESOLVED  # touching 0 is not excluding it


def test_a_finding_holds_over_seeds_only_when_every_seed_interval_says_so():
    assert over_seeds([HOLDS, HOLDS, HOLDS]) == "holds in every seed"
    assert over_seeds([OPPOSITE] * 2) == "the opposite holds in every seed"
    assert over_seeds([HOLDS, UNRESOLVED]) == "not resolved across seeds"
    assert over_seeds([HOLDS, OPPOSITE]) == "not resolved across seeds"
    assert over_seeds([]) == "not resolved across seeds"


def test_figures_print_signed_or_as_n_a():
    assert fmt(0.12345) == "0.123" and fmt(0.5, 2) == "0.50"
    assert fmt(-0.004, sign=True) == "-0.004" and fmt(0.004, sign=True) == "+0.004"
    assert fmt(None) == fmt(math.nan) == fmt(math.inf) == "n/a"
