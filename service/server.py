"""The serving process: load the bundles, warm up, serve gRPC and/or REST until SIGTERM/SIGINT, drain, stop.

`cuae serve` (the command-line layer) parses flags into `Settings` and calls `serve(settings, on_ready)`; this
module never parses arguments or prints. `on_ready(ports)` is called once the servers listen and every bucket is
warmed up, with the bound ports (`grpc_port`, `metrics_port`, `rest_port`; port 0 in the settings picks free ones).
"""

from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import Callable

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


async def serve(settings: Settings, on_ready: Callable[..., None]) -> int:
    """Load, warm up, serve until SIGTERM/SIGINT, drain, stop."""
    try:
        predictor = Predictor.load(settings)
        scenes = load_demo_scenes(settings.demo_scenes) if settings.enable_rest else []
    except (BundleError, ValueError, RuntimeError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    _pin_serving_threads(predictor)
    grpc_server = GrpcServer(predictor, settings) if settings.enable_grpc else None
    ports: dict[str, int] = {}
    if grpc_server is not None:
        metrics_server, _ = start_http_server(settings.metrics_port, addr=settings.host)
        ports |= {"grpc_port": grpc_server.port, "metrics_port": metrics_server.server_port}

    if settings.enable_rest:
        # uvicorn handles SIGTERM/SIGINT itself and re-raises the signal once it has shut down; a no-op handler
        # underneath makes that re-raise harmless, so a drained shutdown exits 0
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: None)
        app = create_app(predictor, grpc_server, scenes)
        config = uvicorn.Config(app, host=settings.host, port=settings.rest_port, log_level="warning",
                                timeout_graceful_shutdown=int(settings.grace_s) + 1, lifespan="on")
        server = uvicorn.Server(config)
        task = asyncio.create_task(server.serve())
        while not server.started and not task.done():
            await asyncio.sleep(0.05)
        if task.done():
            await task
            return 1
        ports["rest_port"] = server.servers[0].sockets[0].getsockname()[1]
        on_ready(**ports)
        await task  # uvicorn handles SIGTERM/SIGINT and runs the lifespan shutdown (drain)
        return 0

    assert grpc_server is not None
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        await grpc_server.start()
    except RuntimeError as exc:  # a failed warm-up: one line and exit 2, with nothing left listening or running
        await grpc_server.stop(grace_s=0.5, drain_delay_s=0.0)
        metrics_server.shutdown()
        metrics_server.server_close()
        raise UsageError(str(exc)) from exc
    on_ready(**ports)
    await stop.wait()
    log.info("signal received: NOT_SERVING, serving on for %.1f s, then draining for up to %.1f s",
             settings.drain_delay_s, settings.grace_s)
    await grpc_server.stop()
    metrics_server.shutdown()
    log.info("metrics server stopped; exiting")
    return 0
