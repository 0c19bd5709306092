"""benchmarks.scale_out's bookkeeping on hand-made call records (no servers): summaries and the kill analysis."""

from __future__ import annotations

import pytest

from benchmarks.scale_out import Call, kill_analysis, summarise

A, B = "127.0.0.1:1", "127.0.0.1:2"


def ok(start: float, end: float, upstream: str) -> Call:
    return Call(start, end, True, "OK", upstream, "h1")


def failed(start: float, end: float, code: str = "UNAVAILABLE") -> Call:
    return Call(start, end, False, code, "", "", "connection reset")


def test_summary_counts_outcomes_replicas_and_hashes():
    calls = [ok(0.0, 0.1, A), ok(0.1, 0.3, B), ok(0.2, 0.3, A), failed(0.3, 0.4)]
    s = summarise(calls, elapsed_s=2.0)
    assert (s["calls"], s["ok"], s["failed"]) == (4, 3, 1)
    assert s["failed_by_code"] == {"UNAVAILABLE": 1} and s["failure_details"] == ["connection reset"]
    assert s["by_upstream"] == {A: 2, B: 1} and s["bundle_hashes"] == ["h1"]
    assert s["targets_per_s"] == 1.5 and s["p50_ms"] == pytest.approx(100.0)


def test_kill_analysis_recovery_is_the_end_of_the_last_disturbed_call():
    before = [ok(0.1 * k, 0.1 * k + 0.05, A if k % 2 else B) for k in range(20)]  # p99 50 ms
    after = [failed(2.0, 2.1), ok(2.0, 2.6, B),  # a failure, then a slow call (> 3 x p99) ending at 2.6 s
             ok(2.7, 2.75, B), ok(2.8, 2.85, B)]
    out = kill_analysis(before + after, kill_at=2.0, dead=A, elapsed_s=3.0)
    assert out["recovery_s"] == pytest.approx(0.6) and out["disturbed_calls"] == 2
    assert out["from_dead_after_kill"] == 0
    assert out["after_recovery"]["ok"] == 2 and out["after_recovery"]["failed"] == 0
    assert out["p99_before_ms"] == pytest.approx(50.0)


def test_kill_analysis_counts_responses_from_the_dead_replica():
    calls = [ok(0.0, 0.05, A), ok(1.1, 1.15, A), ok(1.2, 1.25, B)]
    out = kill_analysis(calls, kill_at=1.0, dead=A, elapsed_s=2.0)
    assert out["from_dead_after_kill"] == 1 and out["recovery_s"] == 0.0
