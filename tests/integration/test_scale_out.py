"""Replicas behind nginx (deploy/nginx) on loopback: the quick version of benchmarks.scale_out, with assertions.

Two replicas of `python -m cuae_cli serve` and Debian's nginx, started here: the same bundle hash and bytes from both,
calls spread over both, a rolling restart of one replica (measured; rolling.failed = 0 needs the SIGTERM drain of
the service-hardening work), and kill -9 of one under load: no response from the dead replica afterwards and no
failure once nginx has marked it down. Skips when nginx is not installed (.ci/run installs it).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from cuae_proto.v1 import predictor_pb2 as pb

from benchmarks import scale_out
from benchmarks.replicas import Balancer, Replica, nginx_binary

pytestmark = [pytest.mark.integration, pytest.mark.slow]

QUICK_ENV = {"CUAE_NEIGHBOUR_BUCKETS": "[16]", "CUAE_POLYLINE_BUCKETS": "[128]"}


@pytest.fixture(scope="module")
def replicas(tmp_path_factory):
    if nginx_binary() is None:
        pytest.skip("nginx is not installed (apt: nginx)")
    from model.trajectory.bundle import make_random_bundle

    bundle = make_random_bundle(tmp_path_factory.mktemp("b") / "bundle", variant="tiny", seed=0)
    reps = [Replica(bundle, threads=1, grace_s=5.0, env=QUICK_ENV, extra=["--listen-after-warm-up"]) for _ in range(2)]
    try:
        scale_out.start_all(reps)
        yield reps
    finally:
        for r in reps:
            r.close()


@pytest.fixture(scope="module")
def requests():
    return [pb.PredictTrajectoriesRequest(scene=s) for s in scale_out.scenes_for_load(16)]


def test_replicas_behind_nginx(replicas, requests, tmp_path: Path):
    same = scale_out.consistency(replicas, requests[0].scene)
    assert same["same_hash"] and same["same_bytes"], same

    with Balancer([r.port for r in replicas], tmp_path / "lb") as lb:
        spread = scale_out.throughput(lb.target, requests, clients=8, duration_s=2.0)
        assert spread["failed"] == 0 and spread["ok"] > 0
        assert set(spread["by_upstream"]) == {r.target for r in replicas}  # both answer, nginx names which
        assert spread["bundle_hashes"] == same["bundle_hashes"]

        rolling = scale_out.rolling_restart(replicas[:1], lb.target, requests, clients=8, settle_s=1.0)
        assert rolling["ok"] > 0 and replicas[0].alive()
        assert set(rolling["failed_by_code"]) <= {"UNAVAILABLE", "CANCELLED"}, rolling["failure_details"]
        # the restarted one is back: nginx retries a replica it marked down after fail_timeout (10 s), so look for
        # its answers in windows of 2 s for up to 16 s
        answered: set[str] = set()
        for _ in range(8):
            answered |= {c.upstream for c in scale_out.closed_loop_calls(lb.target, requests, 4, 2.0) if c.ok}
            if answered == {r.target for r in replicas}:
                break
        assert answered == {r.target for r in replicas}

        killed = scale_out.kill_one(replicas[0], lb.target, requests, clients=8, before_s=1.5, after_s=2.5)
        assert killed["from_dead_after_kill"] == 0
        assert killed["after_recovery"] is not None and killed["after_recovery"]["failed"] == 0
        assert set(killed["after_recovery"]["by_upstream"]) == {replicas[1].target}
        assert set(killed["failed_by_code"]) <= {"UNAVAILABLE"}, killed["failure_details"]


def test_the_rendered_config_is_what_nginx_accepts(tmp_path):
    if nginx_binary() is None:
        pytest.skip("nginx is not installed (apt: nginx)")
    import subprocess

    from benchmarks.replicas import render_nginx_conf

    conf = tmp_path / "nginx.conf"
    conf.write_text(render_nginx_conf("127.0.0.1:1", [50051, 50052, 50053], tmp_path))
    text = conf.read_text()
    assert "${" not in text and text.count("server 127.0.0.1:5005") == 3
    done = subprocess.run([nginx_binary(), "-t", "-c", str(conf), "-p", str(tmp_path)], capture_output=True, text=True,
                          timeout=30)
    assert done.returncode == 0, done.stderr
