"""`python -m benchmarks.serve_faults --quick` end to end (real `cuae serve` subprocesses on loopback).

Only the counts are asserted (no timing: goodput and loop stalls are the benchmark's figures, not a test's).
"""

from __future__ import annotations

import json

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_serve_faults_quick(tmp_path, monkeypatch):
    import benchmarks.common
    from benchmarks import serve_faults

    monkeypatch.setattr(benchmarks.common, "RESULTS_DIR", tmp_path)
    assert serve_faults.main(["--quick", "--name", "serve_faults_test"]) == 0
    result = json.loads((tmp_path / "serve_faults_test.json").read_text())

    fuzz = result["fuzz"]
    assert fuzz["requests"] == 600 and fuzz["unknown"] == 0 and fuzz["internal"] == 0
    assert fuzz["uncounted"] == 0 and fuzz["tracebacks_in_server_log"] == 0
    assert set(fuzz["by_code"]) <= {"OK", "INVALID_ARGUMENT", "RESOURCE_EXHAUSTED", "DEADLINE_EXCEEDED"}

    cases = result["loop"]["cases"]
    assert cases["png_bomb_4096x4096"]["results"] == {"INVALID_ARGUMENT": 8}
    assert cases["rest_17mb_body"]["results"] == {"413": 1} and cases["rest_5mb_name"]["results"] == {"413": 1}
    assert cases["rest_2000_agents"]["results"] == {"422": 1}
    assert cases["rest_1mb_name"]["results"] == {"422": 1} and cases["rest_1mb_name"]["answer_bytes_max"] < 1000
    assert cases["grpc_20000_char_target"]["results"] == {"INVALID_ARGUMENT": 1}
    assert cases["rest_num_samples_string"]["results"] == {"422": 1}
    assert cases["rest_timeout_nan"]["results"] == {"422": 1}
    assert cases["distinct_inline_maps"]["results"] == {"OK": 3}
    assert result["loop"]["source"] == "server event-loop lag monitor"

    assert result["drain"]["lost"] == 0 and all(r["exit_code"] == 0 for r in result["drain"]["rounds"])
    assert all(r["not_serving_after_ms"] is not None for r in result["drain"]["rounds"])  # seen on the Watch
    over = result["overload"]["at_4x"]["by_code"]
    assert set(over) <= {"OK", "RESOURCE_EXHAUSTED", "DEADLINE_EXCEEDED"}  # refused or answered, never lost
    assert result["soak"]["errors"] == 0
    assert result["tracebacks_in_server_log"] == 0, result["first_traceback"]
    assert result["main_server_exit_code"] == 0
