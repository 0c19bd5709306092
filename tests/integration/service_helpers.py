"""Shared helpers of the service integration tests: tiny real bundles, seeded scenes, a server in a thread."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb
from prometheus_client import start_http_server

from service.grpc_server import GrpcServer
from service.predictor import Predictor
from service.settings import Settings


def make_bundles(root: Path) -> tuple[Path, Path]:
    """The real predictors' deterministic untrained bundles (tiny trajectory variant, tiny image model)."""
    from model.image.bundle import make_random_image_bundle
    from model.trajectory.bundle import make_random_bundle

    return make_random_bundle(root / "traj", variant="tiny", seed=0), make_random_image_bundle(root / "img", seed=0)


def make_scene(seed: int, n_agents: int = 4, n_lines: int = 6, scene_id: str = "", dt_s: float = 0.1,
               history: int = 10) -> pb.Scene:
    """A seeded scene: agents driving roughly along x on a few straight lanes, with an inline map."""
    rng = np.random.default_rng(seed)
    scene = pb.Scene(header=pb.Header(stamp_ns=1_000_000_000 + seed, frame_id="map", seq=seed),
                     scene_id=scene_id or f"scene-{seed}")
    for i in range(n_agents):
        x0, y0 = rng.uniform(-30, 30), rng.uniform(-8, 8)
        heading, speed = rng.normal(0, 0.2), rng.uniform(2, 15)
        states = []
        for k in range(history):
            t = -(history - 1 - k) * dt_s
            states.append(pb.AgentState(t_s=round(t, 6), x_m=x0 + speed * np.cos(heading) * t,
                                        y_m=y0 + speed * np.sin(heading) * t, heading_rad=heading, speed_mps=speed))
        scene.agents.append(pb.Agent(agent_id=f"a{i}", agent_type="car", length_m=4.5, width_m=1.8, states=states))
    for j in range(n_lines):
        y = -10 + 4 * j
        pts = [pb.Point2(x_m=float(x), y_m=float(y + rng.normal(0, 0.05))) for x in np.linspace(-60, 60, 25)]
        scene.map.inline_map.polylines.append(pb.Polyline(type="dashed" if j % 2 else "solid", points=pts))
    return scene


def future_for(agent: pb.Agent, frames: int = 30, dt_s: float = 0.1) -> pb.AgentFuture:
    """Constant-velocity ground truth continuing the agent's last state."""
    last = max(agent.states, key=lambda s: s.t_s)
    fut = pb.AgentFuture(agent_id=agent.agent_id)
    for k in range(1, frames + 1):
        t = k * dt_s
        fut.states.append(pb.AgentState(t_s=round(t, 6), x_m=last.x_m + last.speed_mps * np.cos(last.heading_rad) * t,
                                        y_m=last.y_m + last.speed_mps * np.sin(last.heading_rad) * t,
                                        heading_rad=last.heading_rad, speed_mps=last.speed_mps))
    return fut


class SlowModel:
    """Wraps a real TrajectoryPredictor: sleeps before each forward and records batch sizes (for timing tests)."""

    def __init__(self, model: Any, delay_s: float):
        self.model, self.delay_s = model, delay_s
        self.sample_config, self.info = model.sample_config, model.info
        self.batch_sizes: list[int] = []

    def predict(self, batch):
        self.batch_sizes.append(batch.batch_size)
        time.sleep(self.delay_s)
        return self.model.predict(batch)

    def reconstruct(self, batch):
        time.sleep(self.delay_s)
        return self.model.reconstruct(batch)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerThread:
    """A GrpcServer on its own event loop in a daemon thread (tests use the blocking client)."""

    def __init__(self, predictor: Predictor, settings: Settings, with_metrics: bool = False):
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.predictor = predictor

        async def build() -> GrpcServer:
            server = GrpcServer(predictor, settings)
            await server.start()
            return server

        self.server = self.run(build())
        self.target = f"127.0.0.1:{self.server.port}"
        self.metrics_port = None
        if with_metrics:
            self.metrics_http, _ = start_http_server(0, addr="127.0.0.1")
            self.metrics_port = self.metrics_http.server_port

    def run(self, coro, timeout_s: float = 60.0):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout_s)

    def stop_async(self, grace_s: float = 5.0):
        """Start a graceful stop and return its concurrent future."""
        return asyncio.run_coroutine_threadsafe(self.server.stop(grace_s), self.loop)

    def close(self) -> None:
        try:
            self.run(self.server.stop(0.5, drain_delay_s=0.0))
        except Exception:
            pass
        if self.metrics_port is not None:
            self.metrics_http.shutdown()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


def start_server(traj_bundle: Path | None, image_bundle: Path | None, slow_s: float = 0.0,
                 with_metrics: bool = False, **overrides: Any) -> ServerThread:
    from model.image.bundle import load_image_bundle
    from model.trajectory.bundle import load_bundle

    settings = Settings(grpc_port=0, **overrides)
    traj = load_bundle(traj_bundle) if traj_bundle else None
    if traj is not None and slow_s > 0:
        traj = SlowModel(traj, slow_s)
    image = load_image_bundle(image_bundle) if image_bundle else None
    return ServerThread(Predictor(settings, traj, image), settings, with_metrics=with_metrics)
