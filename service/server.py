"""The serving process: load the bundles, bind the ports, warm up, serve gRPC and/or REST until SIGTERM/SIGINT,
drain, stop. A port that cannot be bound or a failed warm-up is a UsageError (one line, exit 2) with nothing left
listening or running; a signal during the warm-up stops the server after it.

`cuae serve` (the command-line layer) parses flags into `Settings` and calls `serve(settings, on_ready)`; this
module never parses arguments or prints. `on_ready(ports)` is called once the servers listen and every bucket is
warmed up, with the bound ports (`grpc_port`, `metrics_port`, `rest_port`; port 0 in the settings picks free ones).
"""

from __future__ import annotations

import asyncio
import logging
import signal
import socket
from collections.abc import Callable
from typing import Any

import uvicorn
from prometheus_client import start_http_server

from model.checkpoint import BundleError
from model.errors import UsageError
from service.cpu_pinning import pin_this_process
from service.grpc_server import GrpcServer
from service.predictor import Predictor
from service.rest_app import create_app, load_demo_scenes
from service.settings import Settings

log = logging.getLogger(__name__)


def _pin_serving_threads(predictor: Predictor) -> None:
    """The serving side of the CPU split (the child pinned itself): every thread of this process, before the
    servers start theirs (they inherit the mask)."""
    split = predictor.cpu_split
    if split is None:
        log.info("CPU pinning off: the scheduler places the serving and compute threads")
        return
    threads = pin_this_process(split.serving_cpus)
    log.info("CPU split: compute process on CPUs %s, serving process (%d threads so far) on CPUs %s",
             list(split.compute_cpus), threads, list(split.serving_cpus))


async def _open_listeners(settings: Settings, predictor: Predictor
                          ) -> tuple[GrpcServer | None, Any | None, socket.socket | None]:
    """Bind every port the settings ask for (gRPC, its metrics, REST) before the warm-up. A port that cannot be
    bound (taken, or a bad host) closes what was bound and the compute process and raises UsageError naming it."""
    grpc_server = metrics_server = rest_socket = None
    host = settings.host
    try:  # gRPC last: a grpc.aio server that never started keeps its bound port open until the process exits
        if settings.enable_grpc:
            metrics_server = _listen("metrics", host, settings.metrics_port,
                                     lambda: start_http_server(settings.metrics_port, addr=host)[0])
        if settings.enable_rest:
            rest_socket = _listen("REST", host, settings.rest_port, lambda: _bind(host, settings.rest_port))
        if settings.enable_grpc:
            grpc_server = _listen("gRPC", host, settings.grpc_port, lambda: GrpcServer(predictor, settings))
    except UsageError:
        _close_metrics(metrics_server)
        if rest_socket is not None:
            rest_socket.close()
        await predictor.stop()
        raise
    return grpc_server, metrics_server, rest_socket


def _listen(what: str, host: str, port: int, open_listener: Callable[[], Any]) -> Any:
    try:
        return open_listener()
    except (OSError, RuntimeError) as exc:  # grpc says RuntimeError("Failed to bind ..."), sockets OSError
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "the address cannot be bound"
        raise UsageError(f"could not serve {what} on {host}:{port}: {reason}") from exc


def _bind(host: str, port: int) -> socket.socket:
    """A bound TCP socket for uvicorn (`Server.serve(sockets=...)`), so that a taken port is our error, not its
    `sys.exit` from inside the event loop."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


async def _warm_up(predictor: Predictor, grpc_server: GrpcServer | None, metrics_server: Any | None) -> None:
    """The one start-up step of every transport: warm the predictor up (through the gRPC server when there is one,
    which listens meanwhile with health NOT_SERVING). A failed warm-up closes whatever started (the gRPC listener,
    the compute process, the metrics server) and raises UsageError, one line and exit 2."""
    try:
        if grpc_server is not None:
            await grpc_server.start()
        else:
            await predictor.start()
    except RuntimeError as exc:
        if grpc_server is not None:
            await grpc_server.stop(grace_s=0.5, drain_delay_s=0.0)
        else:
            await predictor.stop()
        _close_metrics(metrics_server)
        raise UsageError(str(exc)) from exc


def _close_metrics(metrics_server: Any | None) -> None:
    if metrics_server is not None:
        metrics_server.shutdown()
        metrics_server.server_close()


async def _stop(predictor: Predictor, grpc_server: GrpcServer | None, metrics_server: Any | None) -> None:
    """Drain and stop what `_warm_up` started (gRPC: NOT_SERVING, the drain delay, then the grace period)."""
    if grpc_server is not None:
        await grpc_server.stop()
    else:
        await predictor.drain(predictor.settings.grace_s)
        await predictor.stop()
    _close_metrics(metrics_server)
    log.info("stopped; exiting")


async def serve(settings: Settings, on_ready: Callable[..., None]) -> int:
    """Load, warm up, serve until SIGTERM/SIGINT, drain, stop."""
    try:
        predictor = Predictor.load(settings)
        scenes = load_demo_scenes(settings.demo_scenes) if settings.enable_rest else []
    except (BundleError, ValueError, RuntimeError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    _pin_serving_threads(predictor)
    grpc_server, metrics_server, rest_socket = await _open_listeners(settings, predictor)
    ports: dict[str, int] = {}
    if grpc_server is not None:
        ports |= {"grpc_port": grpc_server.port, "metrics_port": metrics_server.server_port}

    stop = asyncio.Event()  # a signal during the warm-up is kept: the server then stops instead of serving
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        await _warm_up(predictor, grpc_server, metrics_server)
    except UsageError:
        if rest_socket is not None:
            rest_socket.close()
        raise
    if rest_socket is not None:
        if not stop.is_set():
            for sig in (signal.SIGTERM, signal.SIGINT):
                loop.remove_signal_handler(sig)  # uvicorn takes the signals over
            return await _serve_rest(settings, predictor, grpc_server, metrics_server, rest_socket, scenes, ports,
                                     on_ready)
        rest_socket.close()
    if not stop.is_set():
        on_ready(**ports)
        await stop.wait()
    log.info("signal received: NOT_SERVING, serving on for %.1f s, then draining for up to %.1f s",
             settings.drain_delay_s, settings.grace_s)
    await _stop(predictor, grpc_server, metrics_server)
    return 0


async def _serve_rest(settings: Settings, predictor: Predictor, grpc_server: GrpcServer | None,
                      metrics_server: Any | None, rest_socket: socket.socket, scenes: list[dict],
                      ports: dict[str, int], on_ready: Callable[..., None]) -> int:
    """Serve REST (and gRPC, already started) under uvicorn until SIGTERM/SIGINT; its lifespan drains and stops."""
    # uvicorn handles SIGTERM/SIGINT itself and re-raises the signal once it has shut down; a no-op handler
    # underneath makes that re-raise harmless, so a drained shutdown exits 0
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: None)
    app = create_app(predictor, grpc_server, scenes)
    config = uvicorn.Config(app, host=settings.host, port=settings.rest_port, log_level="warning",
                            timeout_graceful_shutdown=int(settings.grace_s) + 1, lifespan="on")
    server = uvicorn.Server(config)
    task = asyncio.create_task(server.serve(sockets=[rest_socket]))
    while not server.started and not task.done():
        await asyncio.sleep(0.05)
    if task.done():  # uvicorn did not start (it logged why); its lifespan shutdown has run
        await task
        _close_metrics(metrics_server)
        return 1
    ports["rest_port"] = rest_socket.getsockname()[1]
    on_ready(**ports)
    await task  # uvicorn handles SIGTERM/SIGINT and runs the lifespan shutdown (drain)
    _close_metrics(metrics_server)
    return 0
