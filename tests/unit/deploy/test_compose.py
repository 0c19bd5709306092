"""deploy/: compose's commands, variables, ports and healthchecks match the service's real settings and CLI.

There is no Docker engine here, so the file is checked against the code: every command parses with `cuae serve`'s
parser, every CUAE_* variable is a Settings field, the resulting Settings validate, published ports and
healthchecks and Prometheus targets point at the ports those settings open, and the Dockerfile starts the same
command `make demo` uses.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

from cuae_cli.commands import serve as cli  # noqa: E402
from service.settings import Settings  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
COMPOSE = REPO / "deploy" / "docker-compose.yml"
SUBST = re.compile(r"\$\{(\w+)(?::-([^}]*))?\}")


def substitute(value: str) -> str:
    """Compose variable substitution with every variable unset (defaults apply)."""
    return SUBST.sub(lambda m: m.group(2) or "", value)


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def service_settings(svc: dict, monkeypatch) -> Settings:
    env = {k: substitute(str(v)) for k, v in svc.get("environment", {}).items()}
    for key in env:
        assert key.startswith("CUAE_"), key
        field = key.removeprefix("CUAE_").lower()
        assert field in Settings.model_fields, f"{key} is not a service setting"
    for key in list(Settings.model_fields):
        monkeypatch.delenv(f"CUAE_{key.upper()}", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args([substitute(c) for c in svc["command"]])
    return cli.settings_from_args(args)


def published(svc: dict) -> set[int]:
    return {int(p.split(":")[-1]) for p in svc.get("ports", [])}


def test_grpc_service_matches_settings(compose, monkeypatch):
    svc = compose["services"]["grpc"]
    s = service_settings(svc, monkeypatch)
    assert s.enable_grpc and not s.enable_rest and s.host == "0.0.0.0"
    assert published(svc) == {s.grpc_port, s.metrics_port}
    assert f"127.0.0.1:{s.grpc_port}" in " ".join(svc["healthcheck"]["test"]) and "SERVING" in str(svc["healthcheck"])
    assert str(s.trajectory_bundle).startswith("/bundles/") and all(str(m).startswith("/bundles/") for m in s.maps)
    assert _seconds(svc["stop_grace_period"]) > s.grace_s


def test_rest_service_matches_settings(compose, monkeypatch):
    svc = compose["services"]["rest"]
    s = service_settings(svc, monkeypatch)
    assert s.enable_rest and not s.enable_grpc and s.host == "0.0.0.0"
    assert published(svc) == {s.rest_port}
    assert f"127.0.0.1:{s.rest_port}/readyz" in " ".join(svc["healthcheck"]["test"])
    assert _seconds(svc["stop_grace_period"]) > s.grace_s
    assert str(s.demo_scenes) == "/bundles/demo_scenes.json"  # where `cuae demo` writes them under bundles/


def test_prometheus_scrapes_the_metrics_ports(compose, monkeypatch):
    prom = yaml.safe_load((REPO / "deploy" / "prometheus.yml").read_text())
    targets = {t for job in prom["scrape_configs"] for sc in job["static_configs"] for t in sc["targets"]}
    grpc = service_settings(compose["services"]["grpc"], monkeypatch)
    rest = service_settings(compose["services"]["rest"], monkeypatch)
    assert targets == {f"grpc:{grpc.metrics_port}", f"rest:{rest.rest_port}"}
    deps = compose["services"]["prometheus"]["depends_on"]
    assert all(deps[name]["condition"] == "service_healthy" for name in ("grpc", "rest"))
    mounted = compose["services"]["prometheus"]["volumes"][0].split(":")[0]
    assert (COMPOSE.parent / mounted).resolve() == (REPO / "deploy" / "prometheus.yml").resolve()


def test_dockerfile_layers_and_start_command():
    text = (REPO / "Dockerfile").read_text()
    assert text.index("COPY requirements/lock.txt") < text.index("COPY service service")  # deps before source
    assert 'ENTRYPOINT ["python", "-m", "cuae_cli", "serve"]' in text
    demo = (REPO / "cuae_cli" / "commands" / "demo.py").read_text()
    assert '[sys.executable, "-m", "cuae_cli", "serve", *extra]' in demo  # the demo starts the same command
    for port in (Settings().grpc_port, Settings().metrics_port, Settings().rest_port):
        assert str(port) in text.split("EXPOSE", 1)[1].splitlines()[0]


def _seconds(value: str) -> float:
    m = re.fullmatch(r"(\d+)s", value)
    assert m, value
    return float(m.group(1))
