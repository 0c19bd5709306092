"""The real gRPC server (in a thread and as a subprocess) on a free port, with the real tiny predictors.

Covers every RPC, health, reflection, metrics, determinism (repeat + batch invariance), deadlines, cancellation,
overload, graceful drain and bad input.
"""

from __future__ import annotations

import contextlib
import io
import json
import signal
import subprocess
import sys
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import grpc
import numpy as np
import pytest
from cuae_proto.v1 import predictor_pb2 as pb
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from PIL import Image

from clients.grpc_client import ClientConfig, CuaeClient
from service import metrics
from tests.integration.service_helpers import future_for, make_bundles, make_scene, start_server

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    return make_bundles(tmp_path_factory.mktemp("bundles"))


@pytest.fixture(scope="module")
def server(bundles):
    srv = start_server(*bundles, with_metrics=True, max_batch_size=16, max_wait_ms=20.0)
    yield srv
    srv.close()


@pytest.fixture()
def client(server):
    with CuaeClient(ClientConfig(server.target, timeout_s=30)) as c:
        yield c


def _modes(resp) -> np.ndarray:
    return np.array([[[(p.x_m, p.y_m, p.heading_rad, p.cov_xx_m2, p.cov_xy_m2, p.cov_yy_m2) for p in m.points]
                      for m in a.modes] for a in resp.agents])  # (A, M, T, 6)


def test_every_rpc_health_reflection_and_metrics(server, client):
    info = client.model_info("trajectory")
    assert info.loaded and info.domain == "trajectory" and info.num_modes == 6 and info.future_frames == 30
    assert info.model.bundle_hash and len(info.buckets) >= 2 and info.determinism
    scene = make_scene(1)
    resp = client.predict(scene)
    assert resp.header.seq == scene.header.seq and resp.scene_id == scene.scene_id
    assert [a.agent_id for a in resp.agents] == [a.agent_id for a in scene.agents]  # default: all vehicles
    assert resp.model.bundle_hash == info.model.bundle_hash and resp.method.startswith("sigma:")
    assert resp.timing.compute_us > 0 and resp.timing.batch_size >= len(scene.agents) and resp.timing.bucket
    for agent in resp.agents:
        assert len(agent.modes) == 6
        assert sum(m.probability for m in agent.modes) == pytest.approx(1.0, abs=1e-6)
        assert [m.probability for m in agent.modes] == sorted((m.probability for m in agent.modes), reverse=True)
        pts = agent.modes[0].points
        assert len(pts) == 30 and pts[0].t_s == pytest.approx(0.1) and pts[-1].t_s == pytest.approx(3.0)
        for p in pts:
            assert p.cov_xx_m2 > 0 and p.cov_yy_m2 > 0 and p.cov_xx_m2 * p.cov_yy_m2 >= p.cov_xy_m2**2

    streamed = list(client.predict_stream([make_scene(s) for s in (1, 2, 3)], timeout_s=30))
    assert [r.header.seq for r in streamed] == [1, 2, 3]
    assert np.array_equal(_modes(streamed[0]), _modes(resp))

    rec = client.reconstruct(scene, [future_for(a) for a in scene.agents])
    assert len(rec.agents) == len(scene.agents) and rec.method.startswith("sigma:")
    assert all(np.isfinite([a.metrics.min_ade_m, a.metrics.min_fde_m, a.metrics.nll]).all() for a in rec.agents)
    assert rec.mean_metrics.min_ade_m <= max(a.metrics.min_ade_m for a in rec.agents)

    iinfo = client.model_info("image")
    assert iinfo.loaded and len(iinfo.attribute_names) == 40 and "cxp" in iinfo.image_methods
    images = client.sample_images(names=["Smiling", "Male"], num_samples=3, method="xp", seed=5)
    assert len(images.images_png) == 3 and images.method == "xp" and sum(images.flags) == 2
    assert Image.open(io.BytesIO(images.images_png[0])).size == (64, 64)
    again = client.sample_images(names=["Smiling", "Male"], num_samples=3, method="xp", seed=5)
    assert list(again.images_png) == list(images.images_png)  # same seed, same bytes
    recon = client.reconstruct_image(images.images_png[0], flags=list(images.flags))
    assert Image.open(io.BytesIO(recon.image_png)).size == (64, 64)

    for name in ("", "cuae_proto.v1.TrajectoryPredictor", "cuae_proto.v1.ImagePredictor"):
        assert client.health(name) == "SERVING"

    refl = reflection_pb2_grpc.ServerReflectionStub(client.channel)
    answer = next(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")])))
    names = {s.name for s in answer.list_services_response.service}
    assert {"cuae_proto.v1.TrajectoryPredictor", "cuae_proto.v1.ImagePredictor", "grpc.health.v1.Health"} <= names

    text = urllib.request.urlopen(f"http://127.0.0.1:{server.metrics_port}/metrics", timeout=5).read().decode()
    for metric in ("cuae_request_duration_seconds_bucket", "cuae_batch_size_bucket", "cuae_padding_fraction_bucket",
                   "cuae_queue_depth", "cuae_model_info", 'method="trajectory.Predict"'):
        assert metric in text, metric


def test_same_request_gives_bit_identical_responses(client):
    scene = make_scene(7, n_agents=5)
    first, second = client.predict(scene), client.predict(scene)
    assert [a.SerializeToString(deterministic=True) for a in first.agents] == \
           [a.SerializeToString(deterministic=True) for a in second.agents]


def test_target_alone_or_in_any_batch_agrees(client):
    scene = make_scene(11, n_agents=6)
    alone = {}
    for agent in scene.agents:
        single = pb.Scene()
        single.CopyFrom(scene)
        single.target_ids[:] = [agent.agent_id]
        alone[agent.agent_id] = _modes(client.predict(single))[0]
    together = client.predict(scene)
    for i, agent in enumerate(together.agents):
        np.testing.assert_allclose(_modes(together)[i][..., :2], alone[agent.agent_id][..., :2], atol=1e-5, rtol=0)
    # concurrently with other scenes (other buckets too): batches form across requests
    others = [make_scene(100 + s, n_agents=1 + s % 5, n_lines=2 + 20 * (s % 2)) for s in range(12)]
    with ThreadPoolExecutor(8) as pool:
        futures = [pool.submit(client.predict, s) for s in [scene, *others, scene]]
        results = [f.result() for f in futures]
    assert max(r.timing.batch_size for r in results) > len(scene.agents)  # batching happened
    for r in (results[0], results[-1]):
        np.testing.assert_allclose(_modes(r)[..., :2], _modes(together)[..., :2], atol=1e-5, rtol=0)


def test_bad_input_is_invalid_argument_naming_the_field(client):
    def expect(call, field):
        with pytest.raises(grpc.RpcError) as err:
            call()
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, err.value.details()
        assert field in err.value.details()

    nan = make_scene(3)
    nan.agents[1].states[2].x_m = float("nan")
    expect(lambda: client.predict(nan), "scene.agents[1].states[2].x_m")
    expect(lambda: client.trajectory.Predict(pb.PredictTrajectoriesRequest(), timeout=5), "scene")
    unknown_map = make_scene(3)
    unknown_map.map.map_id = "DR_Nowhere"
    expect(lambda: client.predict(unknown_map), "scene.map.map_id")
    crowd = make_scene(3, n_agents=300, n_lines=0)
    expect(lambda: client.predict(crowd), "scene.agents")
    off_grid = make_scene(3)
    off_grid.agents[0].states[0].t_s = -0.137
    expect(lambda: client.predict(off_grid), "scene.agents[0].states[0].t_s")
    bad_target = make_scene(3)
    bad_target.target_ids.append("ghost")
    expect(lambda: client.predict(bad_target), "scene.target_ids[0]")
    expect(lambda: client.sample_images(names=["Smiling", "Wings"]), "names.names[1]")
    expect(lambda: client.sample_images(flags=[0.0] * 39), "flags.flags")
    expect(lambda: client.sample_images(names=[], num_samples=0), "num_samples")
    expect(lambda: client.reconstruct_image(b"\x89PNG not really", names=[]), "image")
    expect(lambda: client.reconstruct_image(b"x" * (3 * 1024 * 1024), names=[]), "image")  # > max_image_bytes
    expect(lambda: client.reconstruct(make_scene(3), []), "futures")

    # one bad request among good ones fails alone
    good = [make_scene(200 + s) for s in range(6)]
    with ThreadPoolExecutor(7) as pool:
        bad = pool.submit(client.predict, nan)
        oks = [pool.submit(client.predict, s) for s in good]
        assert all(len(f.result().agents) == 4 for f in oks)
        with pytest.raises(grpc.RpcError):
            bad.result()


def _dropped() -> float:
    return sum(metrics.DROPPED_TOTAL.labels("trajectory", r)._value.get() for r in ("expired", "cancelled"))


def _wait_for(cond, timeout_s: float = 10.0, state=None) -> None:
    """Wait until cond() holds; on a timeout the message adds state() (what the server had reached)."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"condition not reached; {state() if state else ''}"
        time.sleep(0.005)


def _trajectory_state(batcher) -> str:
    """The trajectory batcher's queue and this process's drop, refusal and per-code Predict counts."""
    def counts(counter, within: str = ""):
        return {tuple(s.labels.values()): s.value for m in counter.collect() for s in m.samples
                if s.name.endswith("_total") and within in str(s.labels)}
    return (f"queued_units={batcher.queued_units} dropped={counts(metrics.DROPPED_TOTAL, 'trajectory')} "
            f"rejected={counts(metrics.REJECTED_TOTAL)} requests={counts(metrics.REQUESTS_TOTAL, 'trajectory')}")


def test_deadline_cancellation_overload_and_drain(bundles):
    srv = start_server(bundles[0], None, slow_s=0.6, max_batch_size=4, max_queue_size=6, grace_s=5.0)
    model = srv.predictor.trajectory_model
    batcher = srv.predictor.trajectory_batcher
    try:
        with CuaeClient(ClientConfig(srv.target, timeout_s=30, retries=0)) as c, ThreadPoolExecutor(12) as pool:
            forwards0 = len(model.batch_sizes)
            busy = pool.submit(c.predict, make_scene(1, n_agents=1))
            _wait_for(lambda: len(model.batch_sizes) > forwards0)  # the first forward is running
            dropped0, forwards1 = _dropped(), len(model.batch_sizes)
            sent = time.monotonic()
            with pytest.raises(grpc.RpcError) as err:
                c.predict(make_scene(2, n_agents=1), timeout_s=0.15)  # queued behind the busy forward
            assert err.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
            expired = (f"request 2 ended after {time.monotonic() - sent:.3f} s ({err.value.details()!r}), queued "
                       f"units then {batcher.queued_units}, busy forward done: {busy.done()}")
            cancelled = c.trajectory.Predict.future(pb.PredictTrajectoriesRequest(scene=make_scene(3, n_agents=1)))
            _wait_for(lambda: batcher.queued_units >= 2,  # both wait in the queue
                      state=lambda: f"{expired}; now {_trajectory_state(batcher)}, request 3 done: {cancelled.done()}")
            cancelled.cancel()
            busy.result()
            _wait_for(lambda: _dropped() >= dropped0 + 2)  # both dropped before compute ...
            time.sleep(0.2)
            assert len(model.batch_sizes) == forwards1  # ... and no forward ran for them

            # overload: 6 queued targets at most
            futures = [pool.submit(c.predict, make_scene(10 + i, n_agents=2)) for i in range(8)]
            codes = []
            for f in futures:
                try:
                    f.result()
                    codes.append("OK")
                except grpc.RpcError as exc:
                    codes.append(exc.code().name)
            assert "RESOURCE_EXHAUSTED" in codes and "OK" in codes, codes

            # drain: in-flight work finishes, then new work is refused
            n = len(model.batch_sizes)
            inflight = pool.submit(c.predict, make_scene(30, n_agents=1))
            _wait_for(lambda: len(model.batch_sizes) > n)
            stopping = srv.stop_async(grace_s=5.0)
            assert len(inflight.result().agents) == 1
            stopping.result(10)
            with pytest.raises(grpc.RpcError) as err:
                c.predict(make_scene(31), timeout_s=2)
            assert err.value.code() == grpc.StatusCode.UNAVAILABLE
    finally:
        srv.close()


def _assert_cpu_split(pid: int) -> None:
    """`--torch-threads 1 --pin-cpus auto` with the default compute process: on a machine with two CPUs or
    more, every serving thread runs on all CPUs but the last, every thread of the compute child on the last."""
    from service.cpu_pinning import available_cpus, cpu_quota, descendant_pids, plan_split, thread_affinities

    split = plan_split("auto", "process", 1, available_cpus(), cpu_quota())
    if split is None:
        return  # one CPU, or a quota below the mask: nothing is pinned
    assert set(map(frozenset, thread_affinities(pid).values())) == {frozenset(split.serving_cpus)}  # gRPC's threads too
    child_masks = [set(map(frozenset, thread_affinities(k).values())) for k in descendant_pids(pid)]
    assert {frozenset(split.compute_cpus)} in child_masks  # the compute child (beside multiprocessing's tracker)


@pytest.mark.slow
def test_subprocess_server_sigterm_drains_and_exits(bundles, tmp_path):
    cmd = [sys.executable, "-m", "cuae_cli", "serve", "--trajectory-bundle", str(bundles[0]), "--image-bundle",
           str(bundles[1]), "--grpc-port", "0", "--metrics-port", "0", "--grace-s", "5", "--torch-threads", "1",
           "--pin-cpus", "auto"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready["event"] == "ready"
        with CuaeClient(ClientConfig(f"127.0.0.1:{ready['grpc_port']}", timeout_s=30)) as c:
            assert c.health() == "SERVING"
            assert len(c.predict(make_scene(4)).agents) == 4
            text = urllib.request.urlopen(f"http://127.0.0.1:{ready['metrics_port']}/metrics", timeout=5).read()
            assert b'cuae_requests_total{code="OK",method="trajectory.Predict",transport="grpc"}' in text
            _assert_cpu_split(proc.pid)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def _starting_server(bundle, **settings_kw):
    """A GrpcServer over a slow-to-warm model, its start() running on a loop thread: yields (server, model, the
    start future); stops the server and the loop afterwards."""
    import asyncio
    import threading

    from model.trajectory.bundle import load_bundle
    from service.grpc_server import GrpcServer
    from service.predictor import Predictor
    from service.settings import Settings
    from tests.integration.service_helpers import SlowModel

    settings = Settings(grpc_port=0, max_batch_size=2, **settings_kw)
    model = SlowModel(load_bundle(bundle), delay_s=0.15)
    predictor = Predictor(settings, model)
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        server = asyncio.run_coroutine_threadsafe(_build(GrpcServer, predictor, settings), loop).result(10)
        starting = asyncio.run_coroutine_threadsafe(server.start(), loop)
        yield server, model, predictor, starting
        asyncio.run_coroutine_threadsafe(server.stop(0.5), loop).result(10)
    finally:
        loop.call_soon_threadsafe(loop.stop)


def test_not_serving_until_every_bucket_is_warmed_up(bundles):
    with _starting_server(bundles[0]) as (server, model, predictor, starting):
        seen = []
        with CuaeClient(ClientConfig(f"127.0.0.1:{server.port}", timeout_s=5, retries=0)) as c:
            while not starting.done():
                try:
                    seen.append((c.health(timeout_s=1), len(model.batch_sizes)))
                except grpc.RpcError:
                    pass
                time.sleep(0.02)
            starting.result()
            assert c.health() == "SERVING"
        assert seen and seen[0][0] == "NOT_SERVING"
        warm_forwards = len(predictor.buckets) * 2  # every bucket at batch 1 and max_batch_size
        assert len(model.batch_sizes) >= warm_forwards
        assert any(status == "NOT_SERVING" and n < warm_forwards for status, n in seen)  # seen mid warm-up
        assert all(n >= warm_forwards for status, n in seen if status == "SERVING")  # SERVING only after it


async def _build(cls, predictor, settings):
    return cls(predictor, settings)


def test_listen_after_warm_up_refuses_connections_until_warm(bundles):
    """For balancers without health checks (nginx): the port refuses until every bucket is warm, then SERVING."""
    with _starting_server(bundles[0], listen_after_warm_up=True) as (server, _model, _predictor, starting):
        refused, answered_while_warming = 0, []
        with CuaeClient(ClientConfig(f"127.0.0.1:{server.port}", timeout_s=5, retries=0)) as c:
            while not starting.done():
                try:
                    answered_while_warming.append(c.health(timeout_s=0.5))
                except grpc.RpcError as exc:
                    assert exc.code() in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
                    refused += 1
                time.sleep(0.02)
            starting.result()
            assert c.health(timeout_s=5) == "SERVING"
            assert c.predict(make_scene(3)).agents[0].modes  # serves once listening
        assert refused > 0
        assert answered_while_warming in ([], ["SERVING"])  # at most the last poll, racing the listener's start
