"""Measured statements of a paper's claim "A is better than B" (lower error is better), one rule for every table.

A claim holds at one set of weights when the 95 % interval of mean(A) - mean(B) lies below 0; over training seeds it
holds when it holds in every seed (benchmarks.table1_report for seeds in one runs directory, benchmarks.table1_seeds
for seeds of separate tables).
"""

from __future__ import annotations

import math
from typing import Any

HOLDS = "holds"
OPPOSITE = "does not hold (the opposite holds)"
UNRESOLVED = "not resolved (the interval contains 0)"


def verdict(diff_ci: list[float]) -> str:
    """The statement for "A < B" from the interval [lo, hi] of mean(A) - mean(B)."""
    if diff_ci[1] < 0:
        return HOLDS
    if diff_ci[0] > 0:
        return OPPOSITE
    return UNRESOLVED


def over_seeds(per_seed_verdicts: list[str]) -> str:
    """The statement over seeds from each seed's `verdict`."""
    if per_seed_verdicts and all(v == HOLDS for v in per_seed_verdicts):
        return "holds in every seed"
    if per_seed_verdicts and all(v == OPPOSITE for v in per_seed_verdicts):
        return "the opposite holds in every seed"
    return "not resolved across seeds"


def fmt(v: Any, digits: int = 3, sign: bool = False) -> str:
    """A figure for a markdown table: "n/a" for None or a non-finite float."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"
