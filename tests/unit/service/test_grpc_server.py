"""service.grpc_server._handle: a status that can no longer be sent (the call is over) ends the handler quietly."""

from __future__ import annotations

import asyncio

import grpc
import pytest

from service import metrics
from service.errors import DeadlineUnmeetable
from service.grpc_server import _handle


class _Context:
    """A servicer context whose abort fails as grpc's does once the call has ended (deadline passed, client gone)."""

    def __init__(self, abort_error: BaseException) -> None:
        self.abort_error = abort_error
        self.aborted: list[tuple[grpc.StatusCode, str]] = []

    async def abort(self, code: grpc.StatusCode, details: str) -> None:
        self.aborted.append((code, details))
        raise self.abort_error


async def _refused(received: float) -> None:
    raise DeadlineUnmeetable("trajectory: the deadline is -1 ms away")


def _count(code: str) -> float:
    return metrics.REQUESTS_TOTAL.labels("grpc", "test.Predict", code)._value.get()


def test_a_status_sent_normally_propagates_the_abort():
    ctx = _Context(grpc.aio.AbortError("aborted"))
    with pytest.raises(grpc.aio.AbortError):
        asyncio.run(_handle("test.Predict", ctx, _refused))
    assert ctx.aborted[0][0] == grpc.StatusCode.DEADLINE_EXCEEDED


def test_an_abort_after_the_call_ended_is_a_quiet_cancel_and_still_counted():
    before = _count("DEADLINE_EXCEEDED")

    class ExecuteBatchError(Exception):  # stands in for grpc._cython.cygrpc.ExecuteBatchError
        pass

    ctx = _Context(ExecuteBatchError('Failed "execute_batch"'))
    with pytest.raises(asyncio.CancelledError):
        asyncio.run(_handle("test.Predict", ctx, _refused))
    assert ctx.aborted and _count("DEADLINE_EXCEEDED") == before + 1
