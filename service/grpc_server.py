"""The gRPC transport: thin servicers over the Predictor, health, reflection, limits, keepalive, TLS, drain.

Each RPC handler is a few lines: convert (service.convert), await the predictor, convert back. `_handle` maps
service errors to status codes once (service.errors) and records the latency/outcome metrics. Health answers
NOT_SERVING until every bucket is warmed up, and again from the moment SIGTERM arrives: then in-flight work is
drained for up to `grace_s` before the server stops.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

import grpc
from cuae_proto.v1 import predictor_pb2 as pb
from cuae_proto.v1 import predictor_pb2_grpc as pb_grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from service import convert, metrics
from service.errors import ModelNotReady, ServiceError, grpc_code
from service.predictor import Predictor
from service.settings import Settings

log = logging.getLogger(__name__)

SERVICE_NAMES = (
    pb.DESCRIPTOR.services_by_name["TrajectoryPredictor"].full_name,
    pb.DESCRIPTOR.services_by_name["ImagePredictor"].full_name,
)


def _deadline_s(context: grpc.aio.ServicerContext) -> float | None:
    remaining = context.time_remaining()
    return None if remaining is None else time.monotonic() + remaining


def _cancelled(context: grpc.aio.ServicerContext) -> Callable[[], bool]:
    return lambda: context.cancelled()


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
        await context.abort(status, str(exc))
    except asyncio.CancelledError:
        code = "CANCELLED"
        raise
    except Exception as exc:
        if isinstance(exc, grpc.aio.AbortError):
            raise
        log.exception("%s failed", method)
        code = "INTERNAL"
        await context.abort(grpc.StatusCode.INTERNAL, f"internal error: {type(exc).__name__}")
    finally:
        metrics.INFLIGHT.labels("grpc").dec()
        metrics.REQUESTS_TOTAL.labels("grpc", method, code).inc()
        metrics.REQUEST_LATENCY_SECONDS.labels("grpc", method, code).observe(time.monotonic() - received)


class TrajectoryServicer(pb_grpc.TrajectoryPredictorServicer):
    def __init__(self, predictor: Predictor):
        self.p = predictor

    def _cfg(self):
        return self.p.trajectory_sample_config()

    async def _predict(self, request: pb.PredictTrajectoriesRequest, context, received: float):
        req = convert.trajectory_request_from_proto(request, self._cfg(), self.p.maps, self.p.settings)
        resp = await self.p.predict_trajectories(req, received, _deadline_s(context), _cancelled(context))
        return convert.trajectory_response_to_proto(resp)

    async def Predict(self, request, context):
        return await _handle("trajectory.Predict", context, lambda t: self._predict(request, context, t))

    async def PredictStream(self, request_iterator, context):
        async for request in request_iterator:
            yield await _handle("trajectory.PredictStream", context, lambda t, r=request: self._predict(r, context, t))

    async def Reconstruct(self, request, context):
        async def call(received: float):
            req = convert.reconstruct_request_from_proto(request, self._cfg(), self.p.maps, self.p.settings)
            resp = await self.p.reconstruct_trajectories(req, received, _deadline_s(context), _cancelled(context))
            return convert.reconstruct_response_to_proto(resp)

        return await _handle("trajectory.Reconstruct", context, call)

    async def GetModelInfo(self, request, context):
        async def call(_: float):
            return convert.model_info_to_proto(self.p.trajectory_info())

        return await _handle("trajectory.GetModelInfo", context, call)


class ImageServicer(pb_grpc.ImagePredictorServicer):
    def __init__(self, predictor: Predictor):
        self.p = predictor

    async def Predict(self, request, context):
        async def call(received: float):
            names = self.p.image_attribute_names()
            req = convert.image_sample_request_from_proto(request, names,
                                                          self.p.image_info()["image_methods"], self.p.settings)
            resp = await self.p.sample_images(req, received, _deadline_s(context), _cancelled(context))
            return convert.image_response_to_proto(resp)

        return await _handle("image.Predict", context, call)

    async def Reconstruct(self, request, context):
        async def call(received: float):
            names = self.p.image_attribute_names()
            req = convert.image_reconstruct_request_from_proto(request, names, self.p.settings)
            resp = await self.p.reconstruct_image(req, received, _deadline_s(context), _cancelled(context))
            return convert.image_reconstruct_response_to_proto(resp)

        return await _handle("image.Reconstruct", context, call)

    async def GetModelInfo(self, request, context):
        async def call(_: float):
            return convert.model_info_to_proto(self.p.image_info())

        return await _handle("image.GetModelInfo", context, call)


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
        pb_grpc.add_TrajectoryPredictorServicer_to_server(TrajectoryServicer(predictor), self.server)
        pb_grpc.add_ImagePredictorServicer_to_server(ImageServicer(predictor), self.server)
        self.health = health.aio.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        reflection.enable_server_reflection((*SERVICE_NAMES, health.SERVICE_NAME, reflection.SERVICE_NAME),
                                            self.server)
        address = f"{settings.host}:{settings.grpc_port}"
        creds = server_credentials(settings)
        self.port = self.server.add_secure_port(address, creds) if creds else self.server.add_insecure_port(address)
        if self.port == 0:
            raise RuntimeError(f"could not bind gRPC to {address}")

    async def _set_all(self, status: int) -> None:
        for name in ("", *SERVICE_NAMES):
            await self.health.set(name, status)

    async def start(self) -> None:
        """Listen at once (health answers NOT_SERVING), warm up, then report SERVING."""
        await self._set_all(health_pb2.HealthCheckResponse.NOT_SERVING)
        await self.server.start()
        if not self.predictor.ready:
            await self.predictor.start()
        await self._set_all(health_pb2.HealthCheckResponse.SERVING)

    async def stop(self, grace_s: float | None = None) -> None:
        """NOT_SERVING, refuse new RPCs, let in-flight ones finish (up to grace_s), then stop the predictor."""
        grace = self.settings.grace_s if grace_s is None else grace_s
        await self.health.enter_graceful_shutdown()
        await self.server.stop(grace)
        await self.predictor.stop()

    async def wait(self) -> None:
        await self.server.wait_for_termination()


__all__ = ["GrpcServer", "ModelNotReady", "server_options"]
