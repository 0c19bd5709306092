"""The committed stubs under proto/cuae_proto equal what proto/generate.py produces now (fails when stale)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "proto"))


@pytest.mark.skipif(importlib.util.find_spec("grpc_tools") is None, reason="grpcio-tools not installed")
def test_committed_stubs_are_fresh(tmp_path: Path) -> None:
    import generate  # proto/generate.py

    generated = generate.generate(tmp_path)
    assert generated, "generate.py produced no stubs"
    for path in generated:
        rel = path.relative_to(tmp_path)
        committed = REPO / "proto" / rel
        assert committed.is_file(), f"{rel} is generated but not committed; run `make proto`"
        assert committed.read_text() == path.read_text(), f"{rel} is stale; run `make proto` and commit"
    committed_all = {p.relative_to(REPO / "proto") for p in (REPO / "proto" / "cuae_proto").rglob("*_pb2*.py*")}
    assert committed_all == {p.relative_to(tmp_path) for p in generated}, "stray generated files in proto/"


def test_stubs_import_by_package() -> None:
    from cuae_proto.v1 import predictor_pb2, predictor_pb2_grpc

    assert predictor_pb2.DESCRIPTOR.package == "cuae_proto.v1"
    assert hasattr(predictor_pb2_grpc, "TrajectoryPredictorStub")
    assert hasattr(predictor_pb2_grpc, "ImagePredictorServicer")
