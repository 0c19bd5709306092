"""deploy/grafana: every metric (and label) the dashboard queries exists in service/metrics.py, and compose
provisions the dashboard and a data source pointing at its Prometheus.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

from service import metrics  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
GRAFANA = REPO / "deploy" / "grafana"
DASHBOARD = GRAFANA / "dashboards" / "cuae-serve.json"
METRIC = re.compile(r"\b(cuae_[a-z_]+)\b")
GROUPING = re.compile(r"\bby\s*\(([^)]*)\)")
SELECTOR = re.compile(r"\b(cuae_[a-z_]+)\{([^}]*)\}")
SUFFIXES = {"histogram": ("_bucket", "_sum", "_count"), "counter": ("_total",), "gauge": ("",), "info": ("_info",)}


def exposed() -> dict[str, set[str]]:
    """Every series name service/metrics.py exposes -> the labels it carries."""
    out: dict[str, set[str]] = {}
    for obj in vars(metrics).values():
        if hasattr(obj, "_type") and hasattr(obj, "_labelnames"):
            for suffix in SUFFIXES[obj._type]:
                labels = set(obj._labelnames) | ({"le"} if suffix == "_bucket" else set())
                out[obj._name + suffix] = labels
    return out


def expressions() -> list[str]:
    dash = json.loads(DASHBOARD.read_text())
    return [t["expr"] for p in dash["panels"] for t in p["targets"]]


def test_every_queried_metric_and_label_exists():
    series = exposed()
    exprs = expressions()
    assert exprs
    for expr in exprs:
        names = set(METRIC.findall(expr))
        assert names, expr
        for name in names:
            assert name in series, f"{name} (in {expr!r}) is not exposed by service/metrics.py"
        labels = set.union(*(series[n] for n in names))
        for group in GROUPING.findall(expr):
            for label in (x.strip() for x in group.split(",")):
                assert label in labels, f"by ({label}) in {expr!r}: not a label of {sorted(names)}"
        for name, selector in SELECTOR.findall(expr):
            for label in re.findall(r"(\w+)\s*=~?", selector):
                assert label in series[name], f"{label} in {expr!r}: not a label of {name}"


def test_the_dashboard_covers_the_service_signals():
    joined = "\n".join(expressions())
    for needed in ("cuae_request_duration_seconds_bucket", "cuae_batch_size_bucket", "cuae_padding_fraction_sum",
                   "cuae_queue_depth", "cuae_dropped_total", 'code="RESOURCE_EXHAUSTED"', "cuae_rejected_total"):
        assert needed in joined, needed
    assert "by (le, method, code)" in joined  # latency by method and code


def test_compose_provisions_grafana_next_to_prometheus():
    compose = yaml.safe_load((REPO / "deploy" / "docker-compose.yml").read_text())
    graf = compose["services"]["grafana"]
    assert "prometheus" in graf["depends_on"]
    mounts = dict(v.split(":")[:2] for v in graf["volumes"])
    for src in mounts:
        assert (REPO / "deploy" / src).resolve().is_dir(), src
    provider = yaml.safe_load((GRAFANA / "provisioning" / "dashboards" / "cuae.yml").read_text())["providers"][0]
    dash_mount = mounts["./grafana/dashboards"]
    assert provider["options"]["path"] == dash_mount
    assert graf["environment"]["GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH"] == f"{dash_mount}/{DASHBOARD.name}"
    assert mounts["./grafana/provisioning"] == "/etc/grafana/provisioning"
    (source,) = yaml.safe_load((GRAFANA / "provisioning" / "datasources" / "prometheus.yml").read_text())[
        "datasources"]
    prom_port = compose["services"]["prometheus"]["ports"][0].split(":")[-1]
    assert source["url"] == f"http://prometheus:{prom_port}"
    dash = json.loads(DASHBOARD.read_text())
    assert {p["datasource"]["uid"] for p in dash["panels"]} == {source["uid"]}
