"""The service under hostile input, overload and shutdown (issue 11): each finding as a regression test.

Clients only (the real server in a thread on loopback, the REST app through its ASGI client), tiny real bundles.
No timing is asserted: codes, counts, sizes and ordering are.
"""

from __future__ import annotations

import io
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import grpc
import pytest
from cuae_proto.v1 import predictor_pb2 as pb
from fastapi.testclient import TestClient
from google.protobuf import json_format
from grpc_health.v1 import health_pb2, health_pb2_grpc
from PIL import Image

from clients.grpc_client import ClientConfig, CuaeClient
from service import metrics
from tests.integration.service_helpers import future_for, make_bundles, make_scene, start_server

pytestmark = pytest.mark.integration

RPCS = {  # method path -> a valid request of it
    "/cuae_proto.v1.TrajectoryPredictor/Predict": lambda: pb.PredictTrajectoriesRequest(scene=make_scene(1)),
    "/cuae_proto.v1.TrajectoryPredictor/Reconstruct": lambda: pb.ReconstructTrajectoriesRequest(
        scene=make_scene(2, n_agents=1), futures=[future_for(make_scene(2, n_agents=1).agents[0])]),
    "/cuae_proto.v1.TrajectoryPredictor/GetModelInfo": lambda: pb.GetModelInfoRequest(),
    "/cuae_proto.v1.ImagePredictor/Predict": lambda: pb.PredictImagesRequest(num_samples=1),
    "/cuae_proto.v1.ImagePredictor/Reconstruct": lambda: pb.ReconstructImagesRequest(image=b"x"),
}


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    return make_bundles(tmp_path_factory.mktemp("bundles"))


@pytest.fixture(scope="module")
def server(bundles):
    srv = start_server(*bundles, max_batch_size=16)
    yield srv
    srv.close()


def _counted(method: str, code: str) -> float:
    return metrics.REQUESTS_TOTAL.labels("grpc", method, code)._value.get()


def _code(call) -> str:
    try:
        call()
        return "OK"
    except grpc.RpcError as exc:
        return exc.code().name


# ---------------------------------------------------------------- finding 1: corrupt protobuf


@pytest.mark.parametrize("path", sorted(RPCS))
def test_corrupt_protobuf_is_invalid_argument_counted_without_traceback(server, path, caplog):
    short = path.rsplit("/", 2)
    method = f"{'trajectory' if 'Trajectory' in short[1] else 'image'}.{short[2]}"
    before = _counted(method, "INVALID_ARGUMENT")
    with grpc.insecure_channel(server.target) as channel, caplog.at_level(logging.DEBUG):
        call = channel.unary_unary(path)  # raw bytes out, raw bytes back
        with pytest.raises(grpc.RpcError) as err:
            call(b"\xff\xff\xff", timeout=10)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT, err.value.details()
    assert err.value.details().startswith("request: ")
    _wait_for(lambda: _counted(method, "INVALID_ARGUMENT") == before + 1)  # counted as the answer leaves
    assert not [r for r in caplog.records if r.exc_info or "Traceback" in r.getMessage()]


def test_corrupt_message_in_a_stream_is_invalid_argument(server):
    with grpc.insecure_channel(server.target) as channel:
        call = channel.stream_stream("/cuae_proto.v1.TrajectoryPredictor/PredictStream")
        good = pb.PredictTrajectoriesRequest(scene=make_scene(3)).SerializeToString()
        responses = call(iter([good, b"\x0a\xff\xff\xff"]), timeout=10)
        first = pb.PredictTrajectoriesResponse.FromString(next(responses))
        assert len(first.agents) == 4
        with pytest.raises(grpc.RpcError) as err:
            next(responses)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT


# ---------------------------------------------------------------- finding 2: admission at the front door


def test_requests_beyond_the_in_flight_bound_are_refused_early(bundles):
    srv = start_server(bundles[0], None, slow_s=0.5, max_batch_size=1, max_inflight_requests=3, max_queue_size=1000)
    model = srv.predictor.trajectory_model
    try:
        with CuaeClient(ClientConfig(srv.target, timeout_s=30, retries=0)) as c, ThreadPoolExecutor(8) as pool:
            rejected0 = metrics.REJECTED_TOTAL.labels("trajectory", "inflight_full")._value.get()
            forwards0 = len(model.batch_sizes)
            futures = [pool.submit(_code, lambda i=i: c.predict(make_scene(40 + i, n_agents=1))) for i in range(8)]
            codes = [f.result() for f in futures]
        assert codes.count("OK") == 3 and codes.count("RESOURCE_EXHAUSTED") == 5, codes
        assert metrics.REJECTED_TOTAL.labels("trajectory", "inflight_full")._value.get() == rejected0 + 5
        assert len(model.batch_sizes) - forwards0 == 3  # the refused ones never reached the model
    finally:
        srv.close()


def test_work_whose_deadline_cannot_be_met_is_dropped_before_compute(bundles):
    srv = start_server(bundles[0], None, slow_s=0.4, max_batch_size=1)
    model = srv.predictor.trajectory_model
    try:
        with CuaeClient(ClientConfig(srv.target, timeout_s=30, retries=0)) as c, ThreadPoolExecutor(4) as pool:
            for i in range(2):  # the server learns that a forward takes about 0.4 s
                c.predict(make_scene(50 + i, n_agents=1))
            forwards = len(model.batch_sizes) + 1
            busy = pool.submit(c.predict, make_scene(52, n_agents=1))
            _wait_for(lambda: len(model.batch_sizes) == forwards)  # its forward is running
            dropped0 = metrics.DROPPED_TOTAL.labels("trajectory", "deadline_unmeetable")._value.get()
            # 0.3 s left, but the next forward starts after the running one and needs ~0.4 s itself
            assert _code(lambda: c.predict(make_scene(53, n_agents=1), timeout_s=0.3)) == "DEADLINE_EXCEEDED"
            busy.result()
            assert metrics.DROPPED_TOTAL.labels("trajectory", "deadline_unmeetable")._value.get() == dropped0 + 1
            assert len(model.batch_sizes) == forwards  # no forward ran for the dropped request
    finally:
        srv.close()


# ---------------------------------------------------------------- finding 3: limits before expensive parsing


def _png(width: int, height: int) -> bytes:
    buf = io.BytesIO()
    Image.new("L", (width, height)).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def test_huge_all_zero_png_is_refused_before_decoding(server):
    bomb = _png(4096, 4096)
    assert len(bomb) < 100_000  # small on the wire, 16 Mpx once decoded
    with CuaeClient(ClientConfig(server.target, timeout_s=30, retries=0)) as c:
        with pytest.raises(grpc.RpcError) as err:
            c.reconstruct_image(bomb, names=["Smiling"])
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "4096x4096" in err.value.details() and "pixels" in err.value.details()


def test_conversion_runs_off_the_event_loop(server, monkeypatch):
    import service.grpc_server as grpc_server

    seen = []
    original = grpc_server.parse_request

    def spy(*args, **kwargs):
        seen.append(threading.current_thread())
        return original(*args, **kwargs)

    monkeypatch.setattr(grpc_server, "parse_request", spy)
    with CuaeClient(ClientConfig(server.target, timeout_s=30)) as c:
        c.predict(make_scene(5))
    assert seen and all(t is not server.thread for t in seen)  # never the loop's thread


def test_inline_map_cache_is_bounded_in_bytes():
    import numpy as np

    from model.data.scene import MapPolylines
    from service.convert.inline_maps import InlineMapCache, map_nbytes
    from service.settings import Settings

    maps = [MapPolylines([np.column_stack([np.linspace(0, 50, 100), np.full(100, float(i))])], [0]) for i in range(20)]
    per_entry = map_nbytes(maps[0])
    assert per_entry > maps[0].polylines[0].nbytes  # objects around the arrays count too
    cache = InlineMapCache(max_bytes=10 * per_entry)
    for i, m in enumerate(maps):
        cache.put(bytes([i]), m)
    assert cache.nbytes <= 10 * per_entry and len(cache) == 10
    assert cache.get(bytes([19])) is maps[19] and cache.get(bytes([0])) is None
    index = maps[0].index(1.0, 10)  # the segment index a map caches is counted as well
    assert map_nbytes(maps[0], index) > per_entry + index.xy.nbytes
    assert Settings().inline_map_cache_bytes > 0


# ---------------------------------------------------------------- finding 4: bounded error messages


def test_error_messages_do_not_echo_unbounded_input(server):
    scene = make_scene(6)
    scene.target_ids.append("x" * 20_000)
    with CuaeClient(ClientConfig(server.target, timeout_s=30, retries=0)) as c:
        with pytest.raises(grpc.RpcError) as err:
            c.predict(scene)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert err.value.details().startswith("scene.target_ids[0]: ") and len(err.value.details()) < 400


# ---------------------------------------------------------------- finding 5: drain the load-balancer way


def _wait_for(pred, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not reached")
        time.sleep(0.01)


def test_shutdown_reports_not_serving_keeps_serving_then_drains(bundles):
    srv = start_server(bundles[0], None, slow_s=0.3, max_batch_size=1, drain_delay_s=1.0, grace_s=20.0)
    try:
        with grpc.insecure_channel(srv.target) as ch, CuaeClient(ClientConfig(srv.target, timeout_s=30,
                                                                             retries=0)) as c:
            health = health_pb2_grpc.HealthStub(ch)
            watch = health.Watch(health_pb2.HealthCheckRequest(service=""), timeout=60)
            assert next(watch).status == health_pb2.HealthCheckResponse.SERVING
            with ThreadPoolExecutor(4) as pool:
                forwards = len(srv.predictor.trajectory_model.batch_sizes)
                inflight = pool.submit(c.predict, make_scene(60, n_agents=1))
                _wait_for(lambda: len(srv.predictor.trajectory_model.batch_sizes) > forwards)
                started = time.monotonic()
                stopping = srv.stop_async()
                assert next(watch).status == health_pb2.HealthCheckResponse.NOT_SERVING
                check = health.Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
                assert check.status == health_pb2.HealthCheckResponse.NOT_SERVING  # not UNAVAILABLE yet
                late = c.predict(make_scene(61, n_agents=1))  # still served during the drain delay
                assert len(late.agents) == 1 and len(inflight.result().agents) == 1
                stopping.result(30)
                stopped_after_s = time.monotonic() - started
            # the open Watch did not hold the server for the 20 s grace period
            assert stopped_after_s < 10.0
            assert _code(lambda: c.predict(make_scene(62), timeout_s=2)) == "UNAVAILABLE"
    finally:
        srv.close()


# ---------------------------------------------------------------- REST: findings 3, 4 and 8


@pytest.fixture(scope="module")
def rest(bundles):
    from model.image.bundle import load_image_bundle
    from model.trajectory.bundle import load_bundle
    from service.predictor import Predictor
    from service.rest_app import create_app
    from service.settings import Settings

    settings = Settings(enable_rest=True, enable_grpc=False, max_body_bytes=2_000_000)
    predictor = Predictor(settings, load_bundle(bundles[0]), load_image_bundle(bundles[1]))
    with TestClient(create_app(predictor, None, [])) as tc:
        yield tc


def _scene_json(seed: int, **kw) -> dict:
    return json_format.MessageToDict(make_scene(seed, **kw), preserving_proto_field_name=True)


def test_rest_body_beyond_the_limit_is_413(rest):
    body = b'{"scene": {"agents": [' + b"0," * 1_100_000 + b"0]}}"
    r = rest.post("/v1/trajectory/predict", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "2000000" in r.json()["detail"]


def test_rest_counts_are_checked_before_full_validation(rest):
    agent = _scene_json(7)["agents"][0]
    scene = {"agents": [dict(agent, agent_id=str(i)) for i in range(500)]}  # under the body limit, 500 agents
    r = rest.post("/v1/trajectory/predict", json={"scene": scene})
    assert r.status_code == 422
    assert r.json()["field"] == "scene.agents" and "500 agents exceed the limit 256" in r.json()["detail"]


def test_rest_error_bodies_are_bounded(rest):
    scene = _scene_json(8)
    scene["target_ids"] = ["y" * 1_000_000]
    r = rest.post("/v1/trajectory/predict", json={"scene": scene})
    assert r.status_code == 422 and len(r.content) < 1_000


def test_rest_refuses_strings_for_numbers_and_nan_deadlines(rest):
    r = rest.post("/v1/image/predict", json={"names": {"names": ["Smiling"]}, "num_samples": "2"})
    assert r.status_code == 422 and r.json()["field"] == "num_samples"
    for bad in ("nan", "inf", "-5", "soon"):
        r = rest.post("/v1/trajectory/predict", json={"scene": _scene_json(9)}, headers={"x-timeout-ms": bad})
        assert r.status_code == 422 and r.json()["field"] == "x-timeout-ms", (bad, r.text)


# ---------------------------------------------------------------- finding 8: image formats


def test_image_open_only_probes_png_and_jpeg(monkeypatch):
    import PIL.Image

    from service.convert.image import decode_image
    from service.settings import Settings

    calls = []
    original = PIL.Image.open

    def spy(fp, mode="r", formats=None):
        calls.append(formats)
        return original(fp, mode, formats)

    monkeypatch.setattr(PIL.Image, "open", spy)
    buf = io.BytesIO()
    Image.new("RGB", (8, 8)).save(buf, format="BMP")
    from service.errors import InvalidRequest

    with pytest.raises(InvalidRequest, match="not a PNG or JPEG"):
        decode_image(buf.getvalue(), Settings())
    assert calls == [["PNG", "JPEG"]]
