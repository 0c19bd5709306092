"""service.settings: CUAE_ environment, flags over environment, validation."""

import argparse

import pytest
from pydantic import ValidationError

from cuae_cli.commands import serve as cli
from cuae_cli.common import UsageError
from service.settings import Settings


def test_environment_and_defaults(monkeypatch):
    monkeypatch.setenv("CUAE_GRPC_PORT", "6000")
    monkeypatch.setenv("CUAE_MAPS", '["a.osm", "b.osm"]')
    monkeypatch.setenv("CUAE_NEIGHBOUR_BUCKETS", "[64, 8, 8]")
    s = Settings()
    assert s.grpc_port == 6000 and [p.name for p in s.maps] == ["a.osm", "b.osm"]
    assert s.neighbour_buckets == [8, 64] and s.device == "cpu" and s.batching


def test_validation():
    with pytest.raises(ValidationError, match="tls_cert and tls_key"):
        Settings(tls_cert="c.pem")
    with pytest.raises(ValidationError, match="needs tls_cert"):
        Settings(tls_client_ca="ca.pem")
    with pytest.raises(ValidationError):
        Settings(device="tpu")
    with pytest.raises(ValidationError):
        Settings(unknown_knob=1)


def test_flags_override_environment(monkeypatch):
    monkeypatch.setenv("CUAE_MAX_BATCH_SIZE", "8")
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    s = cli.settings_from_args(parser.parse_args(["--max-batch-size", "32", "--no-batching", "--map", "x.osm"]))
    assert s.max_batch_size == 32 and not s.batching and [p.name for p in s.maps] == ["x.osm"]
    assert cli.settings_from_args(parser.parse_args([])).max_batch_size == 8
    with pytest.raises(UsageError, match="--grpc-port"):
        cli.settings_from_args(parser.parse_args(["--grpc-port", "70000"]))


def test_trajectory_precision_resolves_auto_by_device():
    from service.predictor import trajectory_precision

    assert Settings().precision == "auto"
    assert trajectory_precision(Settings(), "cpu") == "float32"
    assert trajectory_precision(Settings(), "cuda:0") == "float64"
    assert trajectory_precision(Settings(precision="float64"), "cpu") == "float64"
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    assert cli.settings_from_args(parser.parse_args(["--precision", "float64"])).precision == "float64"
    with pytest.raises(ValidationError):
        Settings(precision="bfloat16")
