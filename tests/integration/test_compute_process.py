"""`Settings.compute = "process"`: the models in a spawned child (service.compute_process) answer exactly as the
in-process compute thread does, and a child that dies costs the batch in flight (UNAVAILABLE), never the server."""

from __future__ import annotations

import os
import signal

import grpc
import numpy as np
import pytest

from clients.grpc_client import ClientConfig, CuaeClient
from service.errors import InvalidRequest
from service.predictor import Predictor
from service.requests import ImageSampleRequest
from service.settings import Settings
from tests.conftest import torch_threads
from tests.integration.service_helpers import ServerThread, make_bundles, make_scene

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    traj, img = make_bundles(tmp_path_factory.mktemp("bundles"))
    # `cuae serve` applies torch_threads to its own process (the child applies it to itself): so must this one, or
    # the thread server computes with torch's default thread count, whose float32 reductions may split differently
    # (on an AMD EPYC a one-agent scene then differs by 4.7e-7 m from the one-thread child)
    with torch_threads(1):
        started = {}
        for compute in ("thread", "process"):
            settings = Settings(grpc_port=0, trajectory_bundle=traj, image_bundle=img, compute=compute,
                                torch_threads=1, max_batch_size=16)
            started[compute] = ServerThread(Predictor.load(settings), settings)
        yield started
        for srv in started.values():
            srv.close()


def _agents(resp) -> list[bytes]:
    return [a.SerializeToString(deterministic=True) for a in resp.agents]


def test_process_compute_answers_bit_identically_to_the_thread(servers):
    scenes = [make_scene(s, n_agents=1 + s % 4, n_lines=2 + 20 * (s % 2)) for s in range(4)]
    answers = {}
    for compute, srv in servers.items():
        with CuaeClient(ClientConfig(srv.target, timeout_s=60)) as c:
            assert c.health() == "SERVING"
            answers[compute] = ([_agents(c.predict(s)) for s in scenes],
                                list(c.sample_images(names=["Smiling"], num_samples=2, method="cxp", seed=3)
                                     .images_png))
    assert answers["process"] == answers["thread"]
    process = servers["process"].predictor._process
    assert process.pid() not in (None, os.getpid())
    # the model's own input check fails in the child; the error comes back pickled, naming its field
    flags = np.zeros(40, np.float32)
    [refused] = process.run("image", "sample", [ImageSampleRequest(flags, 1000, None, 0)])
    assert isinstance(refused, InvalidRequest) and refused.field == "request" and "num_samples" in refused.problem


def test_a_killed_compute_process_costs_one_batch_and_is_started_again(servers):
    srv = servers["process"]
    scene = make_scene(9, n_agents=3)
    with CuaeClient(ClientConfig(srv.target, timeout_s=60, retries=0)) as c:
        before = _agents(c.predict(scene))
        process = srv.predictor._process
        starts = process.starts
        os.kill(process.pid(), signal.SIGKILL)
        with pytest.raises(grpc.RpcError) as err:
            c.predict(scene)
        assert err.value.code() == grpc.StatusCode.UNAVAILABLE and "compute process" in err.value.details()
        assert _agents(c.predict(scene)) == before  # a new child, the same answer
        assert process.starts == starts + 1 and c.health() == "SERVING"


def test_a_child_that_cannot_load_says_why_in_the_parent(tmp_path):
    from model.checkpoint import BundleError
    from service.compute_process import ComputeProcess

    process = ComputeProcess(Settings(trajectory_bundle=tmp_path / "missing", compute="process"))
    with pytest.raises(BundleError, match="missing"):
        process.start()  # the child's own error, pickled back: not BrokenProcessPool
    assert process.pid() is None  # nothing left running


def test_a_closed_pipe_ends_the_child_by_itself_with_code_0(tmp_path):
    from service.compute_process import ComputeProcess

    traj, _ = make_bundles(tmp_path)
    process = ComputeProcess(Settings(trajectory_bundle=traj, compute="process", torch_threads=1))
    process.start()
    child = process._proc
    process.close()  # the parent's drain is over: the child leaves at once (os._exit), not killed after a wait
    assert child is not None and child.exitcode == 0 and process.pid() is None
