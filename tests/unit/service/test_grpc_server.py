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


class _GrpcBatchError(Exception):
    """Named and placed as grpc's ExecuteBatchError (grpc._cython.cygrpc), which cannot be imported by name."""


_GrpcBatchError.__name__ = "ExecuteBatchError"
_GrpcBatchError.__module__ = "grpc._cython.cygrpc"


def test_an_undeliverable_answer_report_is_one_counted_line_and_others_pass_on():
    from service.grpc_server import quiet_undeliverable_answers

    loop = asyncio.new_event_loop()
    passed_on: list[dict] = []
    loop.set_exception_handler(lambda _loop, report: passed_on.append(report))
    quiet_undeliverable_answers(loop)
    before = metrics.UNDELIVERED_TOTAL.labels("grpc")._value.get()
    try:
        loop.call_exception_handler({"message": "Task exception was never retrieved",
                                     "exception": _GrpcBatchError('Failed "execute_batch"')})
        loop.call_exception_handler({"message": "Task exception was never retrieved",
                                     "exception": RuntimeError("ours")})
        loop.call_exception_handler({"message": "no exception at all"})
    finally:
        loop.close()
    assert metrics.UNDELIVERED_TOTAL.labels("grpc")._value.get() == before + 1
    assert [r["message"] for r in passed_on] == ["Task exception was never retrieved", "no exception at all"]
    assert isinstance(passed_on[0]["exception"], RuntimeError)


class _Admission:
    def enter(self, domain: str) -> None:
        pass

    def leave(self) -> None:
        pass


class _Predictor:
    admission = _Admission()

    def check_deadline(self, domain: str, deadline_s: float | None) -> None:
        pass

    async def offload(self, fn):
        return fn()

    async def offload_answer(self, fn):
        return fn()

    async def prepare_request(self, domain, deadline_s, parse):
        return parse()


class _EndingContext(_Context):
    """A call whose deadline passes while the answer is computed."""

    def __init__(self) -> None:
        super().__init__(grpc.aio.AbortError("aborted"))
        self.remaining_s = [5.0, -0.01]

    def time_remaining(self) -> float:
        return self.remaining_s.pop(0) if len(self.remaining_s) > 1 else self.remaining_s[0]

    def cancelled(self) -> bool:
        return False


def test_an_answer_finished_after_the_deadline_is_not_sent_but_answered_deadline_exceeded():
    from google.protobuf import empty_pb2

    from service.grpc_server import _Servicer

    async def run(req, received, ctx):
        return req

    servicer = _Servicer(_Predictor())
    servicer.domain = "test"
    ctx = _EndingContext()
    with pytest.raises(grpc.aio.AbortError):
        asyncio.run(servicer._rpc("Predict", ctx, b"", empty_pb2.Empty, lambda msg: msg, run, lambda r: r))
    assert ctx.aborted[0][0] == grpc.StatusCode.DEADLINE_EXCEEDED and "not sent" in ctx.aborted[0][1]


def _ipv6_loopback() -> bool:
    import socket

    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.skipif(not _ipv6_loopback(), reason="no IPv6 loopback on this machine")
def test_an_ipv6_host_binds_grpc():
    """`--host ::1` binds gRPC too (the address needs brackets: "::1:0" was refused, "[::1]:0" binds)."""
    from types import SimpleNamespace

    from service.grpc_server import GrpcServer
    from service.settings import Settings

    async def bind() -> int:
        server = GrpcServer(SimpleNamespace(), Settings(host="::1", grpc_port=0))
        await server.server.stop(0)
        return server.port

    assert asyncio.run(bind()) > 0
