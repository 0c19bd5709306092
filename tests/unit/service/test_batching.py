"""service.batching: the pure stack/split core on hand-written requests, and the MicroBatcher shell."""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch

from model.data.batch import SampleConfig, empty_arrays
from model.types import ModePrediction
from service.batching import (
    BatcherConfig,
    Bucket,
    MicroBatcher,
    choose_bucket,
    make_buckets,
    padding_fractions,
    split_outputs,
    stack_requests,
    trim_to_bucket,
)
from service.errors import DeadlineExpired, DeadlineUnmeetable, ModelNotReady, Overloaded

CFG = SampleConfig()


def request(targets: int, neighbours: int, segments: int, tag: float) -> dict[str, np.ndarray]:
    a = empty_arrays(CFG, targets)
    a["hist_xy"][:] = tag
    a["neigh_mask"][:, :neighbours] = True
    a["map_mask"][:, :segments, :3] = True
    return a


def test_buckets_and_choice():
    buckets = make_buckets([16, 64], [32, 200], CFG.max_neighbours, CFG.max_segments)
    assert buckets == [Bucket(16, 32), Bucket(16, 128), Bucket(64, 32), Bucket(64, 128)]
    assert choose_bucket(request(2, 5, 10, 0), buckets) == Bucket(16, 32)
    assert choose_bucket(request(2, 17, 10, 0), buckets) == Bucket(64, 32)
    assert choose_bucket(request(1, 0, 100, 0), buckets) == Bucket(16, 128)
    with pytest.raises(ValueError, match="smaller than the request"):
        trim_to_bucket(request(1, 20, 0, 0), Bucket(16, 32))


def test_stack_and_split_three_requests_keep_order():
    reqs = [request(1, 3, 4, 1.0), request(3, 10, 2, 2.0), request(2, 0, 30, 3.0)]
    batch, sizes = stack_requests(reqs, Bucket(16, 32))
    assert sizes == [1, 3, 2] and batch.batch_size == 6
    assert batch.neigh_xy.shape == (6, 16, CFG.history_frames, 2) and batch.map_xy.shape == (6, 32, 10, 2)
    assert batch.hist_xy[:, 0, 0].tolist() == [1.0, 2.0, 2.0, 2.0, 3.0, 3.0]
    xy = batch.hist_xy[:, :1].unsqueeze(1).expand(6, 2, 30, 2).clone()  # (B, M, T, 2) carrying the tag
    pred = ModePrediction(xy, xy[..., 0], torch.eye(2).expand(6, 2, 30, 2, 2), torch.full((6, 2), 0.5), "m")
    parts = split_outputs(pred, sizes)
    assert [p.xy.shape[0] for p in parts] == [1, 3, 2]
    assert [float(p.xy[0, 0, 0, 0]) for p in parts] == [1.0, 2.0, 3.0] and parts[1].method == "m"
    with pytest.raises(ValueError, match="sizes sum"):
        split_outputs(pred, [1, 2])
    bad = request(1, 0, 0, 0)
    bad["hist_xy"] = bad["hist_xy"][:, :5]
    with pytest.raises(ValueError, match="hist_xy"):
        stack_requests([reqs[0], bad], Bucket(16, 32))


def test_padding_fractions():
    pad_n, pad_p = padding_fractions([request(2, 4, 8, 0)], Bucket(16, 32))
    assert pad_n == pytest.approx(1 - 4 / 16) and pad_p == pytest.approx(1 - 8 / 32)


def test_padding_and_bucket_do_not_change_outputs(tmp_path):
    from model.trajectory.bundle import load_bundle, make_random_bundle

    model = load_bundle(make_random_bundle(tmp_path / "b"))
    rng = np.random.default_rng(0)
    a = request(2, 5, 7, 0.0)
    for name in ("hist_xy", "neigh_xy", "map_xy", "neigh_vel"):
        a[name][:] = rng.normal(0, 5, a[name].shape)
    a["hist_mask"][:] = True
    a["size"][:] = (4.5, 1.8)
    with torch.no_grad():
        small = model.predict(stack_requests([a], Bucket(16, 32))[0])
        large = model.predict(stack_requests([a], Bucket(64, 128))[0])
    np.testing.assert_allclose(small.xy.numpy(), large.xy.numpy(), atol=1e-5, rtol=0)
    np.testing.assert_allclose(small.prob.numpy(), large.prob.numpy(), atol=1e-6, rtol=0)


# ---------------------------------------------------------------- MicroBatcher


class Recorder:
    """run_group that doubles payloads, fails on "bad", and records the groups it saw."""

    def __init__(self, delay_s: float = 0.0):
        self.groups: list[list] = []
        self.delay_s = delay_s

    def __call__(self, key, payloads):
        self.groups.append(list(payloads))
        time.sleep(self.delay_s)
        if "bad" in payloads:
            raise ValueError("poisoned")
        return [2 * p for p in payloads]


@pytest.fixture()
def executor():
    with ThreadPoolExecutor(1) as ex:
        yield ex


async def test_concurrent_requests_form_one_batch(executor):
    rec = Recorder()
    b = MicroBatcher("t", rec, BatcherConfig(max_batch_size=8, max_wait_ms=50), executor)
    b.start()
    results = await asyncio.gather(*(b.submit("k", i) for i in range(3)))
    assert [r for r, _ in results] == [0, 2, 4]
    assert rec.groups == [[0, 1, 2]] and results[0][1].batch_size == 3
    await b.stop()


async def test_max_batch_size_and_groups_by_key(executor):
    rec = Recorder()
    b = MicroBatcher("t", rec, BatcherConfig(max_batch_size=4, max_wait_ms=30), executor)
    b.start()
    calls = [b.submit("a" if i % 2 else "b", i, size=1) for i in range(6)]
    await asyncio.gather(*calls)
    assert all(len(g) <= 4 for g in rec.groups) and sorted(x for g in rec.groups for x in g) == list(range(6))
    assert all(len({p % 2 for p in g}) == 1 for g in rec.groups)  # keys never mixed
    await b.stop()


async def test_disabled_runs_each_alone(executor):
    rec = Recorder()
    b = MicroBatcher("t", rec, BatcherConfig(enabled=False), executor)
    b.start()
    await asyncio.gather(*(b.submit("k", i) for i in range(3)))
    assert rec.groups == [[0], [1], [2]]
    await b.stop()


async def test_queue_bound_deadline_and_cancel(executor):
    rec = Recorder(delay_s=0.2)
    b = MicroBatcher("t", rec, BatcherConfig(max_batch_size=1, max_queue_size=3), executor)
    b.start()
    first = asyncio.create_task(b.submit("k", 1))
    await asyncio.sleep(0.05)  # first is computing
    expired = asyncio.create_task(b.submit("k", 2, deadline_s=time.monotonic() + 0.05))
    cancelled = asyncio.create_task(b.submit("k", 3))
    await asyncio.sleep(0.01)
    with pytest.raises(Overloaded):
        await b.submit("k", 4, size=2)  # 2 queued + 2 > 3
    cancelled.cancel()
    assert (await first)[0] == 2
    with pytest.raises(DeadlineExpired):
        await expired
    with pytest.raises(asyncio.CancelledError):
        await cancelled
    ok = await b.submit("k", 5)
    assert ok[0] == 10
    assert rec.groups == [[1], [5]]  # neither the expired nor the cancelled item reached compute
    await b.stop()


async def test_poisoned_item_fails_alone(executor):
    rec = Recorder()
    b = MicroBatcher("t", rec, BatcherConfig(max_batch_size=8, max_wait_ms=50), executor)
    b.start()
    results = await asyncio.gather(b.submit("k", 1), b.submit("k", "bad"), b.submit("k", 3), return_exceptions=True)
    assert results[0][0] == 2 and results[2][0] == 6 and isinstance(results[1], ValueError)
    await b.stop()


async def test_drain_finishes_work_then_refuses(executor):
    rec = Recorder(delay_s=0.1)
    b = MicroBatcher("t", rec, BatcherConfig(max_batch_size=1), executor)
    b.start()
    tasks = [asyncio.create_task(b.submit("k", i)) for i in range(3)]
    await asyncio.sleep(0.01)
    assert await b.drain(5.0)
    assert [(await t)[0] for t in tasks] == [0, 2, 4]
    with pytest.raises(ModelNotReady):
        await b.submit("k", 9)
    await b.stop()


def test_forward_high_is_the_fit_when_forwards_keep_time_and_above_it_when_they_vary(executor):
    steady = MicroBatcher("t", Recorder(), BatcherConfig(), executor)
    for _ in range(10):
        steady._learn(4, 0.2)
    assert steady.forward_high_s(4) == pytest.approx(0.2)
    varying = MicroBatcher("t", Recorder(), BatcherConfig(), executor)
    for seconds in (0.2, 0.3, 0.15, 0.3, 0.14, 0.28):
        varying._learn(4, seconds)
    assert varying.forward_s(4) < varying.forward_high_s(4) <= 2.0 * varying.forward_s(4)
    assert MicroBatcher("t", Recorder(), BatcherConfig(), executor).forward_high_s(4) is None  # nothing timed yet


class OverrunRecorder(Recorder):
    """Forwards of 0.1 s, except the third, which overruns to 0.4 s (a busy machine)."""

    def __call__(self, key, payloads):
        self.delay_s = 0.4 if len(self.groups) == 2 else 0.1
        return super().__call__(key, payloads)


async def test_work_the_forward_would_answer_after_its_deadline_is_dropped_before_compute(executor):
    rec = OverrunRecorder()
    b = MicroBatcher("t", rec, BatcherConfig(max_batch_size=8), executor)
    b.start()
    for i in range(2):  # the batcher times forwards of about 0.1 s
        await b.submit("k", i)
    busy = asyncio.create_task(b.submit("k", 2))
    await asyncio.sleep(0.02)  # its forward is running (and will overrun); the next ones queue behind it
    now = time.monotonic()
    # admitted on the estimate (the running forward's rest, then 0.1 s), but when the overrun forward ends at
    # about now + 0.38 the next forward cannot end by now + 0.43: dropped, and its batch computes without it
    doomed = asyncio.create_task(b.submit("k", 3, deadline_s=now + 0.43))
    fine = asyncio.create_task(b.submit("k", 4, deadline_s=now + 5.0))
    free = asyncio.create_task(b.submit("k", 5))
    await busy
    with pytest.raises(DeadlineUnmeetable, match="dropped before compute"):
        await doomed
    assert (await fine)[0] == 8 and (await free)[0] == 10
    assert rec.groups[-1] == [4, 5]  # the doomed item never reached the model
    await b.stop()
