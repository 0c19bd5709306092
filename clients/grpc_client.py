"""Python gRPC client of cuae-serve, sync (`CuaeClient`) and asyncio (`AsyncCuaeClient`).

Both are context managers over one reused channel; every call takes a deadline (`timeout_s`, the whole call
including retries) and retries UNAVAILABLE (server warming up, draining or restarting) with capped exponential
backoff. Other errors surface at once as grpc.RpcError with the server's message naming the bad field.
`scene_from_histories` builds the proto Scene from model.data.scene.AgentHistory objects (e.g. a recording).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import grpc
import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb
from cuae_proto.v1 import predictor_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

T = TypeVar("T")
RETRYABLE = frozenset({grpc.StatusCode.UNAVAILABLE})


@dataclass(frozen=True)
class ClientConfig:
    target: str = "127.0.0.1:50051"
    timeout_s: float = 5.0  # default deadline of one call, retries included
    retries: int = 4  # extra attempts on UNAVAILABLE
    backoff_s: float = 0.05  # first wait; doubles per retry
    backoff_max_s: float = 1.0
    max_message_bytes: int = 16 * 1024 * 1024
    keepalive_time_ms: int = 60_000  # no lower than the server's min_client_ping_interval_ms
    tls_ca: Path | None = None  # PEM root to verify the server (TLS)
    tls_cert: Path | None = None  # client certificate + key (mutual TLS)
    tls_key: Path | None = None
    tls_server_name: str | None = None  # override the name checked in the server certificate


def backoff_delays(retries: int, base_s: float, cap_s: float) -> list[float]:
    """Waits before retry 1..retries: base, 2 base, 4 base, ... capped (deterministic, no jitter)."""
    return [min(cap_s, base_s * 2**k) for k in range(retries)]


def channel_options(cfg: ClientConfig) -> list[tuple[str, Any]]:
    opts: list[tuple[str, Any]] = [
        ("grpc.max_receive_message_length", cfg.max_message_bytes),
        ("grpc.max_send_message_length", cfg.max_message_bytes),
        ("grpc.keepalive_time_ms", cfg.keepalive_time_ms),
    ]
    if cfg.tls_server_name:
        opts.append(("grpc.ssl_target_name_override", cfg.tls_server_name))
    return opts


def _credentials(cfg: ClientConfig) -> grpc.ChannelCredentials | None:
    if cfg.tls_ca is None:
        return None
    key = cfg.tls_key.read_bytes() if cfg.tls_key else None
    cert = cfg.tls_cert.read_bytes() if cfg.tls_cert else None
    return grpc.ssl_channel_credentials(cfg.tls_ca.read_bytes(), key, cert)


def _attributes(msg: Any, names: Sequence[str] | None, flags: Sequence[float] | None) -> None:
    if (names is None) == (flags is None):
        raise ValueError("give exactly one of names and flags")
    if names is not None:
        msg.names.names.extend(names)
    else:
        msg.flags.flags.extend(float(f) for f in flags)


def scene_from_histories(agents: Iterable[Any], target_ids: Sequence[str] = (), *, dt_s: float = 0.1,
                         map_id: str | None = None, polylines: Sequence[tuple[str, np.ndarray]] | None = None,
                         stamp_ns: int = 0, frame_id: str = "map", seq: int = 0, scene_id: str = "") -> pb.Scene:
    """AgentHistory objects (last row = now) -> a proto Scene with states at t_s = -(H-1-k) dt_s."""
    scene = pb.Scene(header=pb.Header(stamp_ns=stamp_ns, frame_id=frame_id, seq=seq), scene_id=scene_id,
                     target_ids=list(target_ids))
    for ag in agents:
        H = len(ag.mask)
        states = [
            pb.AgentState(t_s=round(-(H - 1 - k) * dt_s, 6), x_m=float(ag.xy_m[k, 0]), y_m=float(ag.xy_m[k, 1]),
                          heading_rad=float(ag.yaw_rad[k]), speed_mps=float(np.hypot(*ag.vel_mps[k])))
            for k in range(H) if ag.mask[k]
        ]
        scene.agents.append(pb.Agent(agent_id=str(ag.track_id), agent_type=ag.agent_type,
                                     length_m=float(ag.length_m), width_m=float(ag.width_m), states=states))
    if map_id is not None:
        scene.map.map_id = map_id
    elif polylines is not None:
        for typ, pts in polylines:
            scene.map.inline_map.polylines.append(
                pb.Polyline(type=typ, points=[pb.Point2(x_m=float(x), y_m=float(y)) for x, y in pts]))
    return scene


class CuaeClient:
    """Blocking client: `with CuaeClient(ClientConfig(target)) as c: c.predict(scene)`."""

    def __init__(self, cfg: ClientConfig | str = ClientConfig(), sleep: Callable[[float], None] = time.sleep):
        self.cfg = ClientConfig(target=cfg) if isinstance(cfg, str) else cfg
        creds = _credentials(self.cfg)
        opts = channel_options(self.cfg)
        self.channel = (grpc.secure_channel(self.cfg.target, creds, opts) if creds
                        else grpc.insecure_channel(self.cfg.target, opts))
        self.trajectory = pb_grpc.TrajectoryPredictorStub(self.channel)
        self.image = pb_grpc.ImagePredictorStub(self.channel)
        self.health_stub = health_pb2_grpc.HealthStub(self.channel)
        self._sleep = sleep

    def __enter__(self) -> CuaeClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.channel.close()

    def _call(self, method: Callable[..., T], request: Any, timeout_s: float | None) -> T:
        deadline = time.monotonic() + (self.cfg.timeout_s if timeout_s is None else timeout_s)
        delays = backoff_delays(self.cfg.retries, self.cfg.backoff_s, self.cfg.backoff_max_s)
        for attempt in range(len(delays) + 1):
            try:
                return method(request, timeout=max(deadline - time.monotonic(), 0.001))
            except grpc.RpcError as exc:
                retry = exc.code() in RETRYABLE and attempt < len(delays)
                if not retry or time.monotonic() + delays[attempt] >= deadline:
                    raise
                self._sleep(delays[attempt])
        raise AssertionError("unreachable")

    def predict(self, scene: pb.Scene, timeout_s: float | None = None) -> pb.PredictTrajectoriesResponse:
        return self._call(self.trajectory.Predict, pb.PredictTrajectoriesRequest(scene=scene), timeout_s)

    def predict_stream(self, scenes: Iterable[pb.Scene], timeout_s: float | None = None
                       ) -> Iterator[pb.PredictTrajectoriesResponse]:
        """One stream for a planner: a response per scene, in order (no retries inside a stream)."""
        requests = (pb.PredictTrajectoriesRequest(scene=s) for s in scenes)
        return self.trajectory.PredictStream(requests, timeout=timeout_s)

    def reconstruct(self, scene: pb.Scene, futures: Sequence[pb.AgentFuture], timeout_s: float | None = None
                    ) -> pb.ReconstructTrajectoriesResponse:
        req = pb.ReconstructTrajectoriesRequest(scene=scene, futures=list(futures))
        return self._call(self.trajectory.Reconstruct, req, timeout_s)

    def model_info(self, domain: str = "trajectory", timeout_s: float | None = None) -> pb.ModelInfo:
        stub = self.trajectory if domain == "trajectory" else self.image
        return self._call(stub.GetModelInfo, pb.GetModelInfoRequest(), timeout_s)

    def sample_images(self, names: Sequence[str] | None = None, flags: Sequence[float] | None = None,
                      num_samples: int = 4, method: str = "", seed: int = 0, timeout_s: float | None = None
                      ) -> pb.PredictImagesResponse:
        req = pb.PredictImagesRequest(num_samples=num_samples, method=method, seed=seed)
        _attributes(req, names, flags)
        return self._call(self.image.Predict, req, timeout_s)

    def reconstruct_image(self, image: bytes, names: Sequence[str] | None = None,
                          flags: Sequence[float] | None = None, timeout_s: float | None = None
                          ) -> pb.ReconstructImagesResponse:
        req = pb.ReconstructImagesRequest(image=image)
        _attributes(req, names, flags)
        return self._call(self.image.Reconstruct, req, timeout_s)

    def health(self, service: str = "", timeout_s: float | None = None) -> str:
        resp = self._call(self.health_stub.Check, health_pb2.HealthCheckRequest(service=service), timeout_s)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(resp.status)

    def wait_until_serving(self, timeout_s: float = 60.0) -> None:
        """Poll the health service until SERVING (raises TimeoutError)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if self.health(timeout_s=1.0) == "SERVING":
                    return
            except grpc.RpcError:
                pass
            self._sleep(0.1)
        raise TimeoutError(f"{self.cfg.target} not SERVING after {timeout_s} s")


class AsyncCuaeClient:
    """asyncio client: `async with AsyncCuaeClient(cfg) as c: await c.predict(scene)`."""

    def __init__(self, cfg: ClientConfig | str = ClientConfig()):
        self.cfg = ClientConfig(target=cfg) if isinstance(cfg, str) else cfg
        creds = _credentials(self.cfg)
        opts = channel_options(self.cfg)
        self.channel = (grpc.aio.secure_channel(self.cfg.target, creds, opts) if creds
                        else grpc.aio.insecure_channel(self.cfg.target, opts))
        self.trajectory = pb_grpc.TrajectoryPredictorStub(self.channel)
        self.image = pb_grpc.ImagePredictorStub(self.channel)
        self.health_stub = health_pb2_grpc.HealthStub(self.channel)

    async def __aenter__(self) -> AsyncCuaeClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        await self.channel.close()

    async def _call(self, method: Callable[..., Any], request: Any, timeout_s: float | None) -> Any:
        deadline = time.monotonic() + (self.cfg.timeout_s if timeout_s is None else timeout_s)
        delays = backoff_delays(self.cfg.retries, self.cfg.backoff_s, self.cfg.backoff_max_s)
        for attempt in range(len(delays) + 1):
            try:
                return await method(request, timeout=max(deadline - time.monotonic(), 0.001))
            except grpc.aio.AioRpcError as exc:
                retry = exc.code() in RETRYABLE and attempt < len(delays)
                if not retry or time.monotonic() + delays[attempt] >= deadline:
                    raise
                await asyncio.sleep(delays[attempt])
        raise AssertionError("unreachable")

    async def predict(self, scene: pb.Scene, timeout_s: float | None = None) -> pb.PredictTrajectoriesResponse:
        return await self._call(self.trajectory.Predict, pb.PredictTrajectoriesRequest(scene=scene), timeout_s)

    async def predict_stream(self, scenes: AsyncIterator[pb.Scene] | Iterable[pb.Scene],
                             timeout_s: float | None = None) -> AsyncIterator[pb.PredictTrajectoriesResponse]:
        async def requests():
            if hasattr(scenes, "__aiter__"):
                async for s in scenes:
                    yield pb.PredictTrajectoriesRequest(scene=s)
            else:
                for s in scenes:
                    yield pb.PredictTrajectoriesRequest(scene=s)

        async for resp in self.trajectory.PredictStream(requests(), timeout=timeout_s):
            yield resp

    async def reconstruct(self, scene: pb.Scene, futures: Sequence[pb.AgentFuture], timeout_s: float | None = None
                          ) -> pb.ReconstructTrajectoriesResponse:
        req = pb.ReconstructTrajectoriesRequest(scene=scene, futures=list(futures))
        return await self._call(self.trajectory.Reconstruct, req, timeout_s)

    async def model_info(self, domain: str = "trajectory", timeout_s: float | None = None) -> pb.ModelInfo:
        stub = self.trajectory if domain == "trajectory" else self.image
        return await self._call(stub.GetModelInfo, pb.GetModelInfoRequest(), timeout_s)

    async def sample_images(self, names: Sequence[str] | None = None, flags: Sequence[float] | None = None,
                            num_samples: int = 4, method: str = "", seed: int = 0,
                            timeout_s: float | None = None) -> pb.PredictImagesResponse:
        req = pb.PredictImagesRequest(num_samples=num_samples, method=method, seed=seed)
        _attributes(req, names, flags)
        return await self._call(self.image.Predict, req, timeout_s)

    async def health(self, service: str = "", timeout_s: float | None = None) -> str:
        resp = await self._call(self.health_stub.Check, health_pb2.HealthCheckRequest(service=service), timeout_s)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(resp.status)
