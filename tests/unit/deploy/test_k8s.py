"""deploy/k8s: the kustomization renders, every resource validates against the Kubernetes schemas, and the
Deployment's ports, probes, variables and grace periods match the service's real settings (as test_compose does).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")
kubernetes_validate = pytest.importorskip("kubernetes_validate")

from cuae_cli.commands import serve as cli  # noqa: E402
from service.settings import Settings  # noqa: E402
from tests.unit.deploy.kustomize import KustomizeError, render, strategic_merge  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
K8S = REPO / "deploy" / "k8s"
K8S_VERSION = "1.37.0"  # the newest schemas kubernetes-validate==1.37.0 ships
TREES = ["base", "overlays/cpu", "overlays/gpu"]


def by_kind(resources: list[dict]) -> dict[tuple[str, str], dict]:
    return {(r["kind"], r["metadata"]["name"]): r for r in resources}


@pytest.fixture(scope="module", params=TREES)
def tree(request) -> tuple[str, list[dict]]:
    return request.param, render(K8S / request.param)


def container_settings(deployment: dict, monkeypatch) -> Settings:
    """The Settings the container would start with: its args through `cuae serve`'s parser, its env as CUAE_*."""
    c = deployment["spec"]["template"]["spec"]["containers"][0]
    for key in list(Settings.model_fields):
        monkeypatch.delenv(f"CUAE_{key.upper()}", raising=False)
    for item in c["env"]:
        assert item["name"].startswith("CUAE_"), item["name"]
        assert item["name"].removeprefix("CUAE_").lower() in Settings.model_fields, f"{item['name']} is not a setting"
        monkeypatch.setenv(item["name"], item["value"])
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    return cli.settings_from_args(parser.parse_args(c["args"]))


def test_every_resource_validates_against_the_kubernetes_schemas(tree):
    name, resources = tree
    kinds = sorted(r["kind"] for r in resources)
    assert kinds == ["Deployment", "HorizontalPodAutoscaler", "PersistentVolumeClaim", "PodDisruptionBudget",
                     "Service", "Service"], name
    for r in resources:
        kubernetes_validate.validate(r, K8S_VERSION, strict=True)  # raises ValidationError naming the field


def test_the_queue_depth_hpa_variant_validates_and_scales_on_a_real_metric():
    from service import metrics

    (hpa,) = [d for d in yaml.safe_load_all((K8S / "variants" / "hpa-queue-depth.yaml").read_text()) if d]
    kubernetes_validate.validate(hpa, K8S_VERSION, strict=True)
    metric = hpa["spec"]["metrics"][0]["pods"]["metric"]["name"]
    assert metric == metrics.QUEUE_DEPTH._name
    assert hpa["metadata"]["name"] == by_kind(render(K8S / "base"))[("HorizontalPodAutoscaler", "cuae-grpc")][
        "metadata"]["name"]


def test_deployment_matches_the_settings(tree, monkeypatch):
    name, resources = tree
    res = by_kind(resources)
    dep = res[("Deployment", "cuae-grpc")]
    pod = dep["spec"]["template"]
    c = pod["spec"]["containers"][0]
    s = container_settings(dep, monkeypatch)
    assert s.host == "0.0.0.0" and s.enable_grpc
    ports = {p["name"]: p["containerPort"] for p in c["ports"]}
    assert ports == {"grpc": s.grpc_port, "metrics": s.metrics_port}
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        assert c[probe]["grpc"]["port"] == s.grpc_port, probe  # native grpc.health.v1 probes
    assert pod["metadata"]["annotations"]["prometheus.io/port"] == str(s.metrics_port)
    pre_stop_s = c["lifecycle"]["preStop"]["sleep"]["seconds"]
    assert pod["spec"]["terminationGracePeriodSeconds"] > pre_stop_s + s.grace_s
    # the bundles are mounted read-only where the args and maps point
    mount = next(m for m in c["volumeMounts"] if m["name"] == "bundles")
    assert mount["readOnly"] is True
    vol = next(v for v in pod["spec"]["volumes"] if v["name"] == "bundles")
    assert vol["persistentVolumeClaim"]["readOnly"] is True
    assert ("PersistentVolumeClaim", vol["persistentVolumeClaim"]["claimName"]) in res
    assert str(s.trajectory_bundle).startswith(mount["mountPath"] + "/")
    assert all(str(m).startswith(mount["mountPath"] + "/") for m in s.maps)
    assert dep["spec"]["strategy"]["rollingUpdate"]["maxUnavailable"] == 0


def test_services_pdb_and_hpa_select_the_deployment(tree):
    _, resources = tree
    res = by_kind(resources)
    dep = res[("Deployment", "cuae-grpc")]
    labels = dep["spec"]["template"]["metadata"]["labels"]
    assert dep["spec"]["selector"]["matchLabels"].items() <= labels.items()
    named_ports = {p["name"] for p in dep["spec"]["template"]["spec"]["containers"][0]["ports"]}
    cluster, headless = res[("Service", "cuae-grpc")], res[("Service", "cuae-grpc-headless")]
    assert headless["spec"]["clusterIP"] == "None" and cluster["spec"]["type"] == "ClusterIP"
    for svc in (cluster, headless):
        assert svc["spec"]["selector"].items() <= labels.items()
        assert {p["targetPort"] for p in svc["spec"]["ports"]} <= named_ports
    grpc_port = next(p for p in cluster["spec"]["ports"] if p["name"] == "grpc")
    assert grpc_port["appProtocol"] == "kubernetes.io/h2c"
    pdb = res[("PodDisruptionBudget", "cuae-grpc")]
    assert pdb["spec"]["selector"]["matchLabels"].items() <= labels.items()
    assert pdb["spec"]["minAvailable"] < res[("HorizontalPodAutoscaler", "cuae-grpc")]["spec"]["minReplicas"]
    target = res[("HorizontalPodAutoscaler", "cuae-grpc")]["spec"]["scaleTargetRef"]
    assert (target["kind"], target["name"]) == ("Deployment", "cuae-grpc")
    assert all(r["metadata"]["labels"]["app.kubernetes.io/part-of"] == "cuae-serve" for r in resources)


def test_overlays(monkeypatch):
    cpu = by_kind(render(K8S / "overlays" / "cpu"))[("Deployment", "cuae-grpc")]
    gpu = by_kind(render(K8S / "overlays" / "gpu"))[("Deployment", "cuae-grpc")]
    c_cpu, c_gpu = (d["spec"]["template"]["spec"]["containers"][0] for d in (cpu, gpu))
    assert container_settings(cpu, monkeypatch).device == "cpu"
    s_gpu = container_settings(gpu, monkeypatch)
    assert s_gpu.device == "cuda" and "--device" in c_gpu["args"] and c_gpu["args"][-1] == "cuda"
    assert c_gpu["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert "nvidia.com/gpu" not in c_cpu["resources"]["limits"]
    assert c_cpu["resources"]["limits"]["cpu"] == c_cpu["resources"]["requests"]["cpu"]
    assert s_gpu.max_batch_size > container_settings(cpu, monkeypatch).max_batch_size
    # the patch merged env by name: every base variable is still there once
    names = [e["name"] for e in c_gpu["env"]]
    assert len(names) == len(set(names)) and "CUAE_GRACE_S" in names


def test_strategic_merge_and_renderer_errors(tmp_path):
    base = {"containers": [{"name": "a", "env": [{"name": "X", "value": "1"}], "args": ["p", "q"]}]}
    patch = {"containers": [{"name": "a", "env": [{"name": "Y", "value": "2"}], "args": ["r"]}]}
    merged = strategic_merge(base, patch)
    assert merged["containers"][0]["env"] == [{"name": "X", "value": "1"}, {"name": "Y", "value": "2"}]
    assert merged["containers"][0]["args"] == ["r"]
    (tmp_path / "kustomization.yaml").write_text("resources: []\nnamePrefix: x-\n")
    with pytest.raises(KustomizeError, match="namePrefix"):
        render(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "kustomization.yaml").write_text("resources: [d.yaml]\n")
    (bad / "d.yaml").write_text("apiVersion: apps/v1\nkind: Deployment\nmetadata: {name: d}\nspec: {replicas: two}\n")
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(render(bad)[0], K8S_VERSION, strict=True)
