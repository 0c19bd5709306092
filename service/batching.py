"""Dynamic batching: a pure core (bucket choice, stack, split) inside a small asyncio shell (MicroBatcher).

Pure core: a request contributes B_r targets as arrays of `model.data.batch.field_specs` layout. `choose_bucket` picks
the smallest (neighbours, segments) shape bucket that holds every valid slot of the request; `stack_requests` trims
(never drops a valid slot) and concatenates the requests of one bucket; `split_outputs` cuts the ModePrediction back
per request. Masks make padding irrelevant, so a target gives the same output alone or inside any batch.

Shell: `MicroBatcher.submit` enqueues work under a bounded budget (Overloaded beyond it) and refuses at once work
whose deadline lies before its estimated end (`estimated_finish_s`: the running forward's rest, the forwards queued
ahead and its own, each a + b * units fitted to recent forwards; DeadlineUnmeetable, counted as dropped
"deadline_unmeetable"); one loop task takes the
first item, gathers more until `max_batch_size` units or `max_wait_ms` after that item's enqueue time, drops before
compute (counted) the cancelled and expired items and those its forward would answer after their deadline (an
answer nobody can receive is compute taken from the work behind it), groups by key (bucket) and runs each group on
the single compute executor, so the model is only ever touched by one thread. A failing group is retried item by
item, so one bad request fails alone and never poisons its batch.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from model.trajectory.serving import ARRAY_FIELDS, TrajectoryBatch
from model.types import ModePrediction
from service import metrics
from service.errors import DeadlineExpired, DeadlineUnmeetable, ModelNotReady, Overloaded, RequestCancelled

log = logging.getLogger(__name__)

MAX_SPREAD = 2.0  # forward_high_s never more than twice the fitted time
RATIO_FORGET = 0.95  # the spread of forward times is forgotten more slowly than the fit (about 20 forwards)

# fields whose second axis is the neighbour / map-segment slot
NEIGHBOUR_FIELDS = ("neigh_xy", "neigh_yaw", "neigh_vel", "neigh_size", "neigh_type", "neigh_mask")
SEGMENT_FIELDS = ("map_xy", "map_type", "map_mask")


@dataclass(frozen=True, order=True)
class Bucket:
    """A padded shape: neighbour slots and map-segment slots per target."""

    neighbours: int
    segments: int

    @property
    def name(self) -> str:
        return f"n{self.neighbours}_p{self.segments}"


def make_buckets(neighbour_sizes: Sequence[int], segment_sizes: Sequence[int], max_neighbours: int,
                 max_segments: int) -> list[Bucket]:
    """All (n, p) combinations, capped at the sample config's maxima (which are always included)."""
    ns = sorted({min(n, max_neighbours) for n in neighbour_sizes} | {max_neighbours})
    ps = sorted({min(p, max_segments) for p in segment_sizes} | {max_segments})
    return [Bucket(n, p) for n in ns for p in ps]


def used_slots(arrays: dict[str, np.ndarray]) -> tuple[int, int]:
    """(neighbour slots, segment slots) up to the last valid one over the request's targets."""
    neigh_any = arrays["neigh_mask"].any(axis=(0, 2))  # (N,)
    seg_any = arrays["map_mask"].any(axis=(0, 2))  # (P,)
    n = int(np.flatnonzero(neigh_any)[-1]) + 1 if neigh_any.any() else 0
    p = int(np.flatnonzero(seg_any)[-1]) + 1 if seg_any.any() else 0
    return n, p


def choose_bucket(arrays: dict[str, np.ndarray], buckets: Sequence[Bucket]) -> Bucket:
    """The smallest bucket (by padded slots) that holds every valid neighbour and segment of the request."""
    n, p = used_slots(arrays)
    fitting = [b for b in buckets if b.neighbours >= n and b.segments >= p]
    if not fitting:
        raise ValueError(f"request uses {n} neighbour and {p} segment slots; no bucket holds it ({buckets})")
    return min(fitting, key=lambda b: (b.neighbours + b.segments, b.neighbours))


def trim_to_bucket(arrays: dict[str, np.ndarray], bucket: Bucket) -> dict[str, np.ndarray]:
    """View of `arrays` with neighbour/segment axes cut to the bucket; refuses to cut a valid slot."""
    n, p = used_slots(arrays)
    if n > bucket.neighbours or p > bucket.segments:
        raise ValueError(f"bucket {bucket.name} is smaller than the request ({n} neighbours, {p} segments)")
    out = dict(arrays)
    for name in NEIGHBOUR_FIELDS:
        out[name] = arrays[name][:, : bucket.neighbours]
    for name in SEGMENT_FIELDS:
        out[name] = arrays[name][:, : bucket.segments]
    return out


def stack_requests(requests: Sequence[dict[str, np.ndarray]], bucket: Bucket) -> tuple[TrajectoryBatch, list[int]]:
    """Concatenate the requests of one bucket along the batch axis; returns the batch and each request's size."""
    if not requests:
        raise ValueError("stack_requests: no requests")
    trimmed = [trim_to_bucket(r, bucket) for r in requests]
    for i, r in enumerate(trimmed):
        for name in ARRAY_FIELDS:
            if name not in r:
                raise ValueError(f"stack_requests: request {i} lacks field {name!r}")
            ref = trimmed[0][name]
            if r[name].shape[1:] != ref.shape[1:] or r[name].dtype != ref.dtype:
                raise ValueError(
                    f"stack_requests: request {i} field {name!r} has shape {r[name].shape[1:]} {r[name].dtype}, "
                    f"request 0 has {ref.shape[1:]} {ref.dtype}"
                )
    sizes = [int(r["hist_xy"].shape[0]) for r in trimmed]
    stacked = {name: np.concatenate([r[name] for r in trimmed], axis=0) for name in ARRAY_FIELDS}
    return TrajectoryBatch.from_numpy(stacked), sizes


def split_outputs(pred: ModePrediction, sizes: Sequence[int]) -> list[ModePrediction]:
    """Cut a batched prediction back into one ModePrediction per request, in order."""
    total = int(pred.xy.shape[0])
    if sum(sizes) != total:
        raise ValueError(f"split_outputs: sizes sum to {sum(sizes)} but the prediction has {total} rows")
    out, start = [], 0
    for s in sizes:
        sl = slice(start, start + s)
        out.append(ModePrediction(pred.xy[sl], pred.yaw[sl], pred.cov[sl], pred.prob[sl], pred.method))
        start += s
    return out


def padding_fractions(arrays: Sequence[dict[str, np.ndarray]], bucket: Bucket) -> tuple[float, float]:
    """Share of padded neighbour and segment slots in a batch of the given bucket."""
    targets = sum(int(a["hist_xy"].shape[0]) for a in arrays)
    if targets == 0:
        return 0.0, 0.0
    valid_n = sum(int(a["neigh_mask"].any(axis=2).sum()) for a in arrays)
    valid_p = sum(int(a["map_mask"].any(axis=2).sum()) for a in arrays)
    pad_n = 1.0 - valid_n / (targets * bucket.neighbours) if bucket.neighbours else 0.0
    pad_p = 1.0 - valid_p / (targets * bucket.segments) if bucket.segments else 0.0
    return pad_n, pad_p


# ---------------------------------------------------------------- async shell


@dataclass(frozen=True)
class BatcherConfig:
    """Batching knobs (Triton's max_batch_size / max_queue_delay / max_queue_size)."""

    max_batch_size: int = 64  # units (targets or images) per forward
    max_wait_ms: float = 2.0  # after the first item's enqueue time
    max_queue_size: int = 1024  # queued units; beyond it Overloaded
    enabled: bool = True  # False: every item runs alone


@dataclass(frozen=True)
class BatchStats:
    """What one item saw: its queue time and the forward it ran in."""

    queue_s: float
    compute_s: float
    batch_size: int
    key: Hashable


@dataclass
class _Pending:
    key: Hashable
    payload: Any
    size: int
    future: asyncio.Future
    enqueued_s: float
    deadline_s: float | None
    is_cancelled: Callable[[], bool] | None = None
    taken: bool = field(default=False)


# run_group(key, payloads) -> one result per payload (a value or an Exception instance)
RunGroup = Callable[[Hashable, list[Any]], list[Any]]


class MicroBatcher:
    """Gathers work across concurrent requests into batched forwards on one executor thread."""

    def __init__(self, name: str, run_group: RunGroup, cfg: BatcherConfig, executor: Executor,
                 clock: Callable[[], float] = time.monotonic):
        self.name = name
        self.cfg = cfg
        self._run_group = run_group
        self._executor = executor
        self._clock = clock
        self._queue: asyncio.Queue[_Pending] = asyncio.Queue()
        self._carry: _Pending | None = None
        self._queued_units = 0
        self._busy = False
        self._busy_since = 0.0
        self._running_s = 0.0  # the estimated length of the running forward
        self._fit = (0.0, 0.0, 0.0, 0.0, 0.0)  # forgotten sums n, units, seconds, units^2, units*seconds
        self._ratio = (0.0, 0.0, 0.0)  # forgotten sums of weight, ratio, ratio^2 (a forward's time / its fit)
        self._task: asyncio.Task | None = None
        self._accepting = False
        self._idle = asyncio.Event()
        self._idle.set()

    @property
    def queued_units(self) -> int:
        return self._queued_units

    def forward_s(self, units: int) -> float | None:
        """Estimated seconds of one forward of `units`: a + b * units, least squares over the recent forwards
        (exponentially forgotten); None before any forward was timed."""
        n, sx, sy, sxx, sxy = self._fit
        if n <= 0:
            return None
        det = n * sxx - sx * sx
        if det <= 1e-9 * max(1.0, n * sxx):  # one batch size seen so far: proportional to the mean
            return sy / n
        b = (n * sxy - sx * sy) / det
        a = (sy - b * sx) / n
        return max(0.0, a) + max(0.0, b) * units

    def forward_high_s(self, units: int) -> float | None:
        """A forward of `units` estimated high, as deadline decisions need it: the fit times how far recent
        forwards ran over their fitted time (the mean plus two standard deviations of their ratio to it, at
        least 1). On a shared CPU a forward of the same size varies by +-30 %; deciding on the mean let half of
        the batches packed up to their deadlines end after them."""
        mean_s = self.forward_s(units)
        if mean_s is None:
            return None
        w, m, m2 = self._ratio
        spread = 1.0
        if w > 0:
            var = max(0.0, m2 / w - (m / w) ** 2)
            spread = max(1.0, m / w + 2.0 * math.sqrt(var))
        return mean_s * min(spread, MAX_SPREAD)

    def _learn(self, units: int, seconds: float, forget: float = 0.8) -> None:
        fitted = self.forward_s(units)
        if fitted:  # how this forward compares with what the fit expected of it (slowly forgotten)
            r, (w, m, m2) = seconds / fitted, (v * RATIO_FORGET for v in self._ratio)
            self._ratio = (w + 1.0, m + r, m2 + r * r)
        n, sx, sy, sxx, sxy = (v * forget for v in self._fit)
        self._fit = (n + 1, sx + units, sy + seconds, sxx + units * units, sxy + units * seconds)

    def estimated_finish_s(self, units: int = 1) -> float | None:
        """When `units` more submitted now would be computed: the running forward's rest, then the queued units
        ahead in full forwards, then the forward holding these units (None before any forward was timed)."""
        per_forward = self.cfg.max_batch_size if self.cfg.enabled else 1
        full = self.forward_high_s(per_forward)
        if full is None:
            return None
        now = self._clock()
        running = max(0.0, self._running_s - (now - self._busy_since)) if self._busy else 0.0
        ahead, rest = divmod(self._queued_units, per_forward)
        last = self.forward_high_s(min(per_forward, rest + units)) or 0.0
        return now + running + ahead * full + last

    def refuse_unmeetable(self, deadline_s: float | None, units: int = 1) -> None:
        """Raise DeadlineUnmeetable (counted) when the estimated end of the work lies after `deadline_s`. Work
        admitted on an estimate that proves short is dropped before compute when its batch forms (`_drop_late`),
        so a refusal here only answers sooner what could not have been answered in time."""
        if deadline_s is None:
            return
        finish = self.estimated_finish_s(units)
        now = self._clock()
        if finish is not None and finish > deadline_s:
            raise self._unmeetable(f"{self.name}: the deadline is {(deadline_s - now) * 1e3:.0f} ms away, the "
                                   f"forward would end in about {(finish - now) * 1e3:.0f} ms")

    def _unmeetable(self, message: str) -> DeadlineUnmeetable:
        """The error for work whose deadline its forward cannot meet, counted as dropped "deadline_unmeetable"."""
        metrics.DROPPED_TOTAL.labels(self.name, "deadline_unmeetable").inc()
        return DeadlineUnmeetable(message)

    def start(self) -> None:
        if self._task is None:
            self._accepting = True
            self._task = asyncio.get_running_loop().create_task(self._loop(), name=f"batcher-{self.name}")

    async def submit(self, key: Hashable, payload: Any, size: int = 1, deadline_s: float | None = None,
                     is_cancelled: Callable[[], bool] | None = None) -> tuple[Any, BatchStats]:
        """Queue `payload` (worth `size` units) and wait for its result.

        Raises Overloaded when the queue is full, ModelNotReady when not started or draining, DeadlineExpired /
        RequestCancelled when dropped before compute, or the exception its forward raised.
        """
        if not self._accepting:
            raise ModelNotReady(f"{self.name}: not accepting work (warming up or draining)")
        if self._queued_units + size > self.cfg.max_queue_size:
            metrics.REJECTED_TOTAL.labels(self.name, "queue_full").inc()
            raise Overloaded(f"{self.name}: queue full ({self._queued_units} of {self.cfg.max_queue_size} units)")
        self.refuse_unmeetable(deadline_s, size)
        future = asyncio.get_running_loop().create_future()
        item = _Pending(key, payload, size, future, self._clock(), deadline_s, is_cancelled)
        self._queued_units += size
        self._idle.clear()
        metrics.QUEUE_DEPTH.labels(self.name).set(self._queued_units)
        self._queue.put_nowait(item)
        try:
            return await future
        except asyncio.CancelledError:
            future.cancel()  # the loop sees it and drops the item before compute
            raise

    async def drain(self, timeout_s: float | None = None) -> bool:
        """Stop accepting new work and wait until queued and running work is done; True when drained in time."""
        self._accepting = False
        try:
            await asyncio.wait_for(self._idle.wait(), timeout_s)
            return True
        except TimeoutError:
            return False

    async def stop(self) -> None:
        self._accepting = False
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        for item in self._take_all():
            if not item.future.done():
                item.future.set_exception(ModelNotReady(f"{self.name}: server stopped"))

    def _take_all(self) -> list[_Pending]:
        items = [self._carry] if self._carry else []
        self._carry = None
        while not self._queue.empty():
            items.append(self._queue.get_nowait())
        return items

    def _take(self, item: _Pending) -> _Pending:
        self._queued_units -= item.size
        metrics.QUEUE_DEPTH.labels(self.name).set(self._queued_units)
        return item

    async def _next(self, timeout_s: float | None) -> _Pending | None:
        if self._carry is not None:
            item, self._carry = self._carry, None
            return item
        if timeout_s is None:
            return await self._queue.get()
        if not self._queue.empty():
            return self._queue.get_nowait()
        if timeout_s <= 0:
            return None
        try:
            return await asyncio.wait_for(self._queue.get(), timeout_s)
        except TimeoutError:
            return None

    async def _gather(self) -> list[_Pending]:
        first = self._take(await self._next(None))
        batch, units = [first], first.size
        if not self.cfg.enabled:
            return batch
        wait_until = first.enqueued_s + self.cfg.max_wait_ms / 1000.0
        while units < self.cfg.max_batch_size:
            item = await self._next(wait_until - self._clock())
            if item is None:
                await asyncio.sleep(0)  # let RPCs already received on this loop finish converting and enqueue
                item = await self._next(0.0)
            if item is None:
                break
            if units + item.size > self.cfg.max_batch_size:
                self._carry = item  # starts the next batch (still counted as queued)
                break
            batch.append(self._take(item))
            units += item.size
        return batch

    def _admit(self, batch: list[_Pending]) -> list[_Pending]:
        """Drop before compute (counted) what was cancelled, what has expired, and what this forward could not
        finish before its deadline (`_drop_late`)."""
        now, alive = self._clock(), []
        for item in batch:
            if item.future.done():  # cancelled by the awaiting coroutine
                metrics.DROPPED_TOTAL.labels(self.name, "cancelled").inc()
            elif item.is_cancelled is not None and item.is_cancelled():
                metrics.DROPPED_TOTAL.labels(self.name, "cancelled").inc()
                item.future.set_exception(RequestCancelled(f"{self.name}: cancelled before compute"))
            elif item.deadline_s is not None and item.deadline_s <= now:
                metrics.DROPPED_TOTAL.labels(self.name, "expired").inc()
                item.future.set_exception(DeadlineExpired(f"{self.name}: deadline passed after "
                                                          f"{(now - item.enqueued_s) * 1e3:.1f} ms in the queue"))
            else:
                alive.append(item)
        return self._drop_late(alive, now)

    def _drop_late(self, items: list[_Pending], now: float) -> list[_Pending]:
        """The items this forward can answer in time, in their queue order; the others are dropped (counted
        "deadline_unmeetable"). Under overload an answer computed after its deadline is compute lost twice: it
        reaches nobody, and it delayed the work behind it into missing its own deadline too.

        Kept: the largest set whose forward, estimated high (`forward_high_s` of its units), ends before the
        earliest deadline in it, taken latest deadline first (work without a deadline first of all, never
        dropped). The end grows and the deadlines shrink along that order, so the first item that would end late
        ends the set. Nothing is dropped before a forward has been timed."""
        if self.forward_high_s(1) is None or all(item.deadline_s is None for item in items):
            return items
        order = sorted(items, key=lambda item: -math.inf if item.deadline_s is None else -item.deadline_s)
        kept, units, end_s = 0, 0, now
        for item in order:
            end_s = now + self.forward_high_s(units + item.size)
            if item.deadline_s is not None and item.deadline_s < end_s:
                break
            kept, units = kept + 1, units + item.size
        for item in order[kept:]:
            item.future.set_exception(self._unmeetable(
                f"{self.name}: the deadline is {(item.deadline_s - now) * 1e3:.0f} ms away, a forward with it would "
                f"end in about {(end_s - now) * 1e3:.0f} ms or later; dropped before compute"))
        late = {id(item) for item in order[kept:]}
        return [item for item in items if id(item) not in late]

    async def _loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            batch = await self._gather()
            self._busy, self._busy_since = True, self._clock()
            try:
                alive = self._admit(batch)
                self._running_s = self.forward_high_s(sum(i.size for i in alive)) or 0.0
                groups: dict[Hashable, list[_Pending]] = {}
                for item in alive:
                    groups.setdefault(item.key, []).append(item)
                for key, items in groups.items():
                    await self._run(loop, key, items)
            except Exception:  # never let the loop die: fail the batch, keep serving
                log.exception("%s: batch failed outside the forward", self.name)
                for item in batch:
                    if not item.future.done():
                        item.future.set_exception(RuntimeError(f"{self.name}: internal batching error"))
            finally:
                self._busy = False
                if self._queue.empty() and self._carry is None:
                    self._idle.set()

    async def _run(self, loop: asyncio.AbstractEventLoop, key: Hashable, items: list[_Pending]) -> None:
        start = self._clock()
        try:
            results = await loop.run_in_executor(self._executor, self._run_group, key, [i.payload for i in items])
            if len(results) != len(items):
                raise RuntimeError(f"run_group returned {len(results)} results for {len(items)} items")
        except Exception as exc:
            if len(items) > 1:  # isolate the poisoned item: rerun each alone
                log.warning("%s: batch of %d failed (%s); retrying items alone", self.name, len(items), exc)
                for item in items:
                    await self._run(loop, key, [item])
                return
            results = [exc]
        compute_s = self._clock() - start
        units = sum(i.size for i in items)
        self._learn(units, compute_s)
        metrics.BATCH_SIZE.labels(self.name).observe(units)
        metrics.COMPUTE_SECONDS.labels(self.name, str(key)).observe(compute_s)
        metrics.INFERENCE_COUNT.labels(self.name).inc(units)
        metrics.EXECUTION_COUNT.labels(self.name).inc()
        for item, result in zip(items, results, strict=True):
            metrics.QUEUE_SECONDS.labels(self.name).observe(start - item.enqueued_s)
            if item.future.done():
                continue
            if isinstance(result, BaseException):
                item.future.set_exception(result)
            else:
                item.future.set_result((result, BatchStats(start - item.enqueued_s, compute_s, units, key)))
