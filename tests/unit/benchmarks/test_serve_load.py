"""benchmarks.serve_load's comparison with Triton: medians over rounds, the best Triton configuration, per-round
ratios, and the bit-identity check over every first response."""

from __future__ import annotations

import pytest
from cuae_proto.v1 import predictor_pb2 as pb

from benchmarks.serve_load import ServerConfig, _compare_runs


def _run(tps: float, p99: float) -> dict:
    return {"clients": 8, "requests": 100, "targets_per_s": tps, "p50_ms": p99 / 2, "p99_ms": p99}


def _first(x: float) -> pb.PredictTrajectoriesResponse:
    resp = pb.PredictTrajectoriesResponse()
    resp.agents.add(agent_id="a0").modes.add(probability=x)
    return resp


def test_compare_runs_takes_medians_and_the_best_triton_configuration():
    runs = {
        "process_b64": [_run(100, 50), _run(120, 40), _run(90, 70)],  # median 100 targets/s, p99 50 ms
        "thread_b64": [_run(70, 80), _run(75, 90), _run(60, 70)],
    }
    triton = {
        "b64": [_run(80, 60), _run(85, 55), _run(70, 65)],  # median 80
        "b16": [_run(78, 50), _run(90, 45), _run(72, 60)],  # median 78: b64 is the best Triton
    }
    row = _compare_runs(runs, triton, "process_b64", [_first(1.0)] * 12)
    assert row["triton_best"] == "b64"
    assert row["throughput_ratio"] == pytest.approx(100 / 80)
    assert row["p99_ratio"] == pytest.approx(50 / 60)
    assert row["configs"]["thread_b64"]["throughput_ratio"] == pytest.approx(70 / 80)
    # within each round against the faster Triton of that round
    assert row["round_ratios"] == pytest.approx([100 / 80, 120 / 90, 90 / 72])
    assert row["outputs_bit_identical"]
    assert _compare_runs(runs, triton, "process_b64", [_first(1.0), _first(0.5)])["outputs_bit_identical"] is False


def test_server_config_parses_compute_and_batch_bound():
    assert ServerConfig.parse("thread:16") == ServerConfig("thread", 16)
    assert ServerConfig.parse("process").name == "process_b64"
