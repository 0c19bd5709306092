"""The gRPC transport: thin servicers over the Predictor, health, reflection, limits, keepalive, TLS, drain.

Requests arrive as raw bytes (no deserializer is registered) and each handler does, in order: take an admission
slot (Predictor.admission: RESOURCE_EXHAUSTED beyond the in-flight bound, before a byte is parsed), refuse a
deadline that cannot be met, then parse + validate + convert off the event loop (Predictor.offload, a thread
pool), await the predictor, and serialize the response off the loop too. Bytes that are not the request message
are INVALID_ARGUMENT naming `request`, counted like any other answer, with no traceback (issue 11).
`_handle` maps service errors to status codes once (service.errors) and records the latency/outcome metrics.

Health answers NOT_SERVING until every bucket is warmed up (or, with `listen_after_warm_up`, the bound port
refuses connections until then, for balancers that fail over on a refused connect but not on a status). On SIGTERM
(`stop`): NOT_SERVING on Check and Watch at once while serving on for `drain_delay_s` (load balancers move away),
then the listener closes (new RPCs are refused: UNAVAILABLE, which clients retry elsewhere), requests in flight
finish (up to `grace_s`; the drain ends after DRAIN_QUIET_S with nothing in flight, so an RPC accepted as the
listener closed is not cancelled), and then the server stops at once, cancelling what is left open (health Watch
streams) instead of waiting the full grace.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

import grpc
from cuae_proto.v1 import predictor_pb2 as pb
from google.protobuf.message import DecodeError, Message
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from service import convert, metrics
from service.errors import DeadlineExpired, InvalidRequest, ModelNotReady, ServiceError, grpc_code
from service.predictor import Predictor
from service.settings import Settings

log = logging.getLogger(__name__)
DRAIN_QUIET_S = 0.25  # the drain ends after this long with nothing in flight (RPCs accepted at the close arrive)

TRAJECTORY = pb.DESCRIPTOR.services_by_name["TrajectoryPredictor"]
IMAGE = pb.DESCRIPTOR.services_by_name["ImagePredictor"]
SERVICE_NAMES = (TRAJECTORY.full_name, IMAGE.full_name)


def parse_request(data: bytes, message_type: type[Message]) -> Message:
    """Raw request bytes -> the request message; anything else is InvalidRequest naming `request`."""
    try:
        return message_type.FromString(data)
    except (DecodeError, ValueError) as exc:  # upb raises DecodeError (ValueError for some invalid UTF-8)
        raise InvalidRequest("request", f"not a valid {message_type.DESCRIPTOR.full_name} "
                                        f"({len(data)} bytes): {exc}") from exc


def _deadline_s(context: grpc.aio.ServicerContext) -> float | None:
    remaining = context.time_remaining()
    return None if remaining is None else time.monotonic() + remaining


def _cancelled(context: grpc.aio.ServicerContext) -> Callable[[], bool]:
    return lambda: context.cancelled()


def _call_over(context: grpc.aio.ServicerContext) -> bool:
    """The client's deadline has passed or it cancelled: an answer sent now could not be delivered."""
    remaining = context.time_remaining()
    return context.cancelled() or (remaining is not None and remaining <= 0)


def is_undeliverable_answer(error: BaseException | None) -> bool:
    """grpc's ExecuteBatchError: sending an answer failed because the call had already ended (the client's deadline
    passed, or it left, between the handler's return and the send). grpc re-raises it in its own task when its
    cancellation watcher has not yet seen the end, and asyncio would log a traceback; nothing of ours failed."""
    kind = type(error)
    return kind.__name__ == "ExecuteBatchError" and kind.__module__.startswith("grpc")


def quiet_undeliverable_answers(loop: asyncio.AbstractEventLoop) -> None:
    """Route asyncio's unhandled-exception reports of undeliverable answers (see `is_undeliverable_answer`) to one
    counted warning line; every other report goes on to the handler that was there before (asyncio's default)."""
    previous = loop.get_exception_handler()

    def handler(loop_: asyncio.AbstractEventLoop, report: dict[str, Any]) -> None:
        if is_undeliverable_answer(report.get("exception")):
            metrics.UNDELIVERED_TOTAL.labels("grpc").inc()
            log.warning("an answer was not delivered: the call had ended before it was sent (%s)",
                        report.get("exception"))
        elif previous is not None:
            previous(loop_, report)
        else:
            loop_.default_exception_handler(report)

    loop.set_exception_handler(handler)


async def _abort(context: grpc.aio.ServicerContext, status: grpc.StatusCode, details: str) -> None:
    """context.abort, or a quiet end when the call is already over: a deadline that passed while the request was
    handled (gRPC has sent DEADLINE_EXCEEDED itself) or a client that left makes the abort's send fail inside grpc
    (an ExecuteBatchError), which grpc would log as an unexpected servicer error."""
    try:
        await context.abort(status, details)
    except grpc.aio.AbortError:
        raise
    except Exception as exc:  # noqa: BLE001 - grpc's internal error types are private (grpc._cython)
        log.debug("%s not sent, the call is already over: %s (%s)", status.name, details, type(exc).__name__)
        raise asyncio.CancelledError() from None


async def _handle(method: str, context: grpc.aio.ServicerContext, call: Callable[[float], Awaitable[Any]]) -> Any:
    """Run one RPC body with error mapping and metrics."""
    received = time.monotonic()
    code = "OK"
    metrics.INFLIGHT.labels("grpc").inc()
    try:
        return await call(received)
    except ServiceError as exc:
        status = grpc_code(exc)
        code = status.name
        await _abort(context, status, str(exc))
    except asyncio.CancelledError:
        code = "CANCELLED"
        raise
    except Exception as exc:
        if isinstance(exc, grpc.aio.AbortError):
            raise
        log.exception("%s failed", method)
        code = "INTERNAL"
        await _abort(context, grpc.StatusCode.INTERNAL, f"internal error: {type(exc).__name__}")
    finally:
        metrics.INFLIGHT.labels("grpc").dec()
        metrics.REQUESTS_TOTAL.labels("grpc", method, code).inc()
        metrics.REQUEST_LATENCY_SECONDS.labels("grpc", method, code).observe(time.monotonic() - received)


class _Servicer:
    """Shared steps of every RPC: admission, early deadline check, off-loop parse/convert/serialize."""

    domain = ""

    def __init__(self, predictor: Predictor):
        self.p = predictor

    async def _rpc(self, method: str, context, data: bytes, message_type: type[Message],
                   to_request: Callable[[Message], Any], run: Callable[[Any, float, Any], Awaitable[Any]],
                   to_proto: Callable[[Any], Message]) -> bytes:
        async def call(received: float) -> bytes:
            self.p.admission.enter(self.domain)
            try:
                deadline_s = _deadline_s(context)
                self.p.check_deadline(self.domain, deadline_s)
                req = await self.p.prepare_request(self.domain, deadline_s,
                                                 lambda: to_request(parse_request(data, message_type)))
                resp = await run(req, received, context)
                answer = await self.p.offload_answer(lambda: to_proto(resp).SerializeToString())
                if _call_over(context):  # grpc could not send it: the client already has its status
                    raise DeadlineExpired("request: the deadline passed (or the client left) while the answer "
                                          "was being prepared; not sent")
                return answer
            finally:
                self.p.admission.leave()

        return await _handle(f"{self.domain}.{method}", context, call)


class TrajectoryServicer(_Servicer):
    domain = "trajectory"

    def _cfg(self):
        return self.p.trajectory_sample_config()

    def _predict_request(self, msg):
        return convert.trajectory_request_from_proto(msg, self._cfg(), self.p.maps, self.p.settings)

    async def _run_predict(self, req, received: float, context):
        return await self.p.predict_trajectories(req, received, _deadline_s(context), _cancelled(context))

    async def Predict(self, data: bytes, context) -> bytes:
        return await self._rpc("Predict", context, data, pb.PredictTrajectoriesRequest, self._predict_request,
                               self._run_predict, convert.trajectory_response_to_proto)

    async def PredictStream(self, request_iterator: AsyncIterator[bytes], context) -> AsyncIterator[bytes]:
        async for data in request_iterator:
            yield await self._rpc("PredictStream", context, data, pb.PredictTrajectoriesRequest,
                                  self._predict_request, self._run_predict, convert.trajectory_response_to_proto)

    async def Reconstruct(self, data: bytes, context) -> bytes:
        async def run(req, received: float, ctx):
            return await self.p.reconstruct_trajectories(req, received, _deadline_s(ctx), _cancelled(ctx))

        return await self._rpc(
            "Reconstruct", context, data, pb.ReconstructTrajectoriesRequest,
            lambda msg: convert.reconstruct_request_from_proto(msg, self._cfg(), self.p.maps, self.p.settings),
            run, convert.reconstruct_response_to_proto)

    async def GetModelInfo(self, data: bytes, context) -> bytes:
        async def run(_req, _received: float, _ctx):
            return self.p.trajectory_info()

        return await self._rpc("GetModelInfo", context, data, pb.GetModelInfoRequest, lambda msg: msg, run,
                               convert.model_info_to_proto)


class ImageServicer(_Servicer):
    domain = "image"

    async def Predict(self, data: bytes, context) -> bytes:
        def to_request(msg):
            return convert.image_sample_request_from_proto(msg, self.p.image_attribute_names(),
                                                           self.p.image_info()["image_methods"], self.p.settings)

        async def run(req, received: float, ctx):
            return await self.p.sample_images(req, received, _deadline_s(ctx), _cancelled(ctx))

        return await self._rpc("Predict", context, data, pb.PredictImagesRequest, to_request, run,
                               convert.image_response_to_proto)

    async def Reconstruct(self, data: bytes, context) -> bytes:
        def to_request(msg):
            return convert.image_reconstruct_request_from_proto(msg, self.p.image_attribute_names(),
                                                                self.p.settings)

        async def run(req, received: float, ctx):
            return await self.p.reconstruct_image(req, received, _deadline_s(ctx), _cancelled(ctx))

        return await self._rpc("Reconstruct", context, data, pb.ReconstructImagesRequest, to_request, run,
                               convert.image_reconstruct_response_to_proto)

    async def GetModelInfo(self, data: bytes, context) -> bytes:
        async def run(_req, _received: float, _ctx):
            return self.p.image_info()

        return await self._rpc("GetModelInfo", context, data, pb.GetModelInfoRequest, lambda msg: msg, run,
                               convert.model_info_to_proto)


def raw_handler(service, servicer: _Servicer) -> grpc.GenericRpcHandler:
    """Method handlers for every method of `service` (a ServiceDescriptor) with bytes in and bytes out."""
    handlers = {}
    for method in service.methods:
        behaviour = getattr(servicer, method.name)
        if method.client_streaming and method.server_streaming:
            handlers[method.name] = grpc.stream_stream_rpc_method_handler(behaviour)
        elif not (method.client_streaming or method.server_streaming):
            handlers[method.name] = grpc.unary_unary_rpc_method_handler(behaviour)
        else:
            raise RuntimeError(f"{service.full_name}/{method.name}: streaming kind not handled; update grpc_server")
    return grpc.method_handlers_generic_handler(service.full_name, handlers)


def server_options(settings: Settings) -> list[tuple[str, int]]:
    return [
        ("grpc.max_receive_message_length", settings.max_message_bytes),
        ("grpc.max_send_message_length", settings.max_message_bytes),
        ("grpc.keepalive_time_ms", settings.keepalive_time_ms),
        ("grpc.keepalive_timeout_ms", settings.keepalive_timeout_ms),
        ("grpc.keepalive_permit_without_calls", 1),
        ("grpc.http2.min_ping_interval_without_data_ms", settings.min_client_ping_interval_ms),
        ("grpc.http2.max_pings_without_data", 0),
    ]


def server_credentials(settings: Settings) -> grpc.ServerCredentials | None:
    """TLS when tls_cert/tls_key are set; mutual TLS when tls_client_ca is set too."""
    if settings.tls_cert is None or settings.tls_key is None:
        return None
    pair = (settings.tls_key.read_bytes(), settings.tls_cert.read_bytes())
    ca = settings.tls_client_ca.read_bytes() if settings.tls_client_ca is not None else None
    return grpc.ssl_server_credentials([pair], root_certificates=ca, require_client_auth=ca is not None)


class GrpcServer:
    """A started-on-demand grpc.aio server around a Predictor (port 0 picks a free port: see `.port`)."""

    def __init__(self, predictor: Predictor, settings: Settings):
        self.predictor = predictor
        self.settings = settings
        self.server = grpc.aio.server(options=server_options(settings))
        self.server.add_generic_rpc_handlers((raw_handler(TRAJECTORY, TrajectoryServicer(predictor)),
                                              raw_handler(IMAGE, ImageServicer(predictor))))
        self.health = health.aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        reflection.enable_server_reflection((*SERVICE_NAMES, health.SERVICE_NAME, reflection.SERVICE_NAME),
                                            self.server)
        host = f"[{settings.host}]" if ":" in settings.host else settings.host  # an IPv6 literal needs brackets
        address = f"{host}:{settings.grpc_port}"
        creds = server_credentials(settings)
        self.port = self.server.add_secure_port(address, creds) if creds else self.server.add_insecure_port(address)
        if self.port == 0:
            raise RuntimeError(f"could not bind gRPC to {address}")
        self.started = False  # set once `start` has warmed up and reported SERVING

    async def _set_all(self, status: int) -> None:
        for name in ("", *SERVICE_NAMES):
            await self.health.set(name, status)

    async def start(self) -> None:
        """Listen at once (health answers NOT_SERVING), warm up, then report SERVING; or, with
        `listen_after_warm_up`, warm up first (the bound port refuses connections meanwhile) and then listen."""
        quiet_undeliverable_answers(asyncio.get_running_loop())
        await self._set_all(health_pb2.HealthCheckResponse.NOT_SERVING)
        if not self.settings.listen_after_warm_up:
            await self.server.start()
        if not self.predictor.ready:
            await self.predictor.start()
        if self.settings.listen_after_warm_up:
            await self.server.start()
        await self._set_all(health_pb2.HealthCheckResponse.SERVING)
        self.started = True

    async def stop(self, grace_s: float | None = None, drain_delay_s: float | None = None) -> None:
        """NOT_SERVING, serve on for the drain delay, refuse new RPCs, finish in-flight ones, stop (see the module)."""
        grace = self.settings.grace_s if grace_s is None else grace_s
        delay = self.settings.drain_delay_s if drain_delay_s is None else drain_delay_s
        await self.health.enter_graceful_shutdown()  # NOT_SERVING on Check, and sent to every open Watch
        log.info("NOT_SERVING; serving on for %.1f s, then draining for up to %.1f s", delay, grace)
        await asyncio.sleep(delay)
        closing = asyncio.create_task(self.server.stop(grace))  # closes the listener, new RPCs are refused
        drained = await self.predictor.admission.wait_idle(grace, quiet_s=min(DRAIN_QUIET_S, grace))
        if not drained:
            log.warning("%d requests still in flight after %.1f s; cancelling them",
                        self.predictor.admission.inflight, grace)
        await self.server.stop(0)  # cancel what is left open (health Watch streams) now, not after the grace
        await closing
        await self.predictor.stop()
        log.info("stopped: in-flight requests %s", "finished" if drained else "cancelled")

    async def wait(self) -> None:
        await self.server.wait_for_termination()


__all__ = ["GrpcServer", "ModelNotReady", "parse_request", "server_options"]
