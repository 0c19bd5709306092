"""The service under hostile input, overload, shutdown and a soak, probed as clients over loopback.

`python -m benchmarks.serve_faults [--quick] [--fuzz N] [--soak-s S] [--phases loop,fuzz,...] [--name serve_faults]`

Servers are real `cuae serve` subprocesses on the tiny demo bundles (random-init weights): a main one with gRPC and
REST in one process (one event loop), and, for the drain probe, short-lived gRPC-only ones. Phases, in order:
 - loop: while hostile requests run (a 4096x4096 all-zero PNG, a 29 MB JSON with 20,000 agents, a 33 MB body, a
   20 MB name, distinct inline maps just under the message limit, a 20,000-character target id, a string for a
   number, a NaN deadline), a probe
   calls health Check every 10 ms; `loop.max_stall_ms` is the server's own event-loop lag monitor
   (`cuae_event_loop_lag_max_seconds`) when the server exports it, else the probe's worst Check latency;
 - fuzz: N requests over the five RPCs (trajectory Predict/Reconstruct/GetModelInfo, image Predict/Reconstruct)
   made from valid requests by bit flips, truncations, random bytes and extreme values, sent as raw bytes; counts
   per status code, `fuzz.unknown` and `fuzz.internal` must be 0, and every request must be counted by the server
   (`cuae_requests_total`) with no traceback in its log;
 - overload: on a gRPC-only server with a compute-dominated model (cuae_clusters, random-init; tiny with --quick):
   the saturated capacity (32 closed-loop clients, OK/s), then open-loop Poisson arrivals at 4x that rate, with a
   deadline that requests at capacity meet (2 x their p99) and again with the issue's 50 ms;
   `overload.goodput_ratio` = OK/s at 4x over the capacity (target >= 0.8), with the p99 of the admitted (OK)
   requests and the server's own rejected/dropped counts;
 - drain: clients load a gRPC-only server, SIGTERM it; clients act like a load balancer (a health Watch moves new
   requests to the main server on NOT_SERVING, UNAVAILABLE is retried there); `drain.lost` counts requests that
   ended in any other error (target 0), with the times from SIGTERM to NOT_SERVING, the last answer and the exit;
 - soak: 8 closed-loop clients for --soak-s seconds: errors and the server's RSS growth.
The CPU is shared with the client: absolute rates move with the machine's load (recorded before and after).
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common import environment, write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "proto"))

TRAJ = "/cuae_proto.v1.TrajectoryPredictor/"
IMAGE = "/cuae_proto.v1.ImagePredictor/"


# ---------------------------------------------------------------- servers


def start_server(bundles: tuple[Path, Path | None], log_path: Path, *args: str, rest: bool = False,
                 timeout_s: float = 600.0) -> tuple[subprocess.Popen, dict[str, int]]:
    """A `cuae serve` subprocess; returns it and its ready line (ports)."""
    cmd = [sys.executable, "-m", "cuae_cli.main", "serve", "--trajectory-bundle", str(bundles[0]),
           "--grpc-port", "0", "--metrics-port", "0", "--torch-threads", "1", "--log-level", "WARNING", *args]
    if bundles[1] is not None:
        cmd += ["--image-bundle", str(bundles[1])]
    if rest:
        cmd += ["--rest", "--rest-port", "0"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto")])}
    log = open(log_path, "w")  # noqa: SIM115 - the subprocess writes into it until it exits
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else ""
    try:
        return proc, json.loads(line)
    except json.JSONDecodeError as exc:
        proc.kill()
        raise RuntimeError(f"server did not start: {line!r}; see {log_path}") from exc


def stop_server(proc: subprocess.Popen, timeout_s: float = 60.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def supports_flag(flag: str) -> bool:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto")])}
    out = subprocess.run([sys.executable, "-m", "cuae_cli.main", "serve", "--help"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120)
    return flag in out.stdout


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def scrape(port: int) -> dict[tuple[str, tuple], float]:
    """Prometheus samples of the server: (name, sorted labels) -> value."""
    import urllib.request

    from prometheus_client.parser import text_string_to_metric_families

    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for fam in text_string_to_metric_families(text) for s in fam.samples}


def grpc_requests_counted(samples: dict) -> float:
    return sum(v for (name, labels), v in samples.items()
               if name == "cuae_requests_total" and dict(labels).get("transport") == "grpc")


def counter_deltas(before: dict, after: dict, names: tuple[str, ...]) -> dict[str, float]:
    """How much each labelled sample of the counters `names` grew between two scrapes."""
    out = {}
    for (name, labels), value in after.items():
        if name in names:
            key = name + "{" + ",".join(f"{k}={v}" for k, v in labels) + "}"
            out[key] = value - before.get((name, labels), 0.0)
    return {k: v for k, v in out.items() if v}


def loop_lag_max_s(samples: dict) -> float | None:
    return samples.get(("cuae_event_loop_lag_max_seconds", ()))


def tracebacks(log_path: Path) -> int:
    return Path(log_path).read_text(errors="replace").count("Traceback")


def first_traceback(log_path: Path, lines: int = 40) -> str:
    """The first traceback of a server log and the lines after it ("" when there is none): what to look at."""
    text = Path(log_path).read_text(errors="replace")
    at = text.find("Traceback")
    return "" if at < 0 else "\n".join(text[at:].splitlines()[:lines])


# ---------------------------------------------------------------- requests


def make_scene(seed: int, n_agents: int = 8, n_lines: int = 8):
    """One target (a0) among neighbours on a few lanes (seeded): benchmarks.serve_load's scenes."""
    from benchmarks.serve_load import make_scene as load_scene

    return load_scene(seed, n_agents, n_lines, prefix="faults")


def future_of(agent, frames: int = 30):
    from cuae_proto.v1 import predictor_pb2 as pb

    last = max(agent.states, key=lambda s: s.t_s)
    fut = pb.AgentFuture(agent_id=agent.agent_id)
    for k in range(1, frames + 1):
        t = 0.1 * k
        fut.states.append(pb.AgentState(t_s=round(t, 6), x_m=last.x_m + last.speed_mps * np.cos(last.heading_rad) * t,
                                        y_m=last.y_m + last.speed_mps * np.sin(last.heading_rad) * t,
                                        heading_rad=last.heading_rad, speed_mps=last.speed_mps))
    return fut


def png_bytes(image: Any, **save: Any) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format="PNG", **save)
    return buf.getvalue()


def seed_requests() -> dict[str, list[bytes]]:
    """Valid serialized requests per RPC path (the material the fuzzer mutates)."""
    from cuae_proto.v1 import predictor_pb2 as pb
    from PIL import Image

    rng = np.random.default_rng(0)
    scenes = [make_scene(i, n_agents=3 + i % 4, n_lines=2 + i % 3) for i in range(6)]
    face = png_bytes(Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)))
    return {
        TRAJ + "Predict": [pb.PredictTrajectoriesRequest(scene=s).SerializeToString() for s in scenes],
        TRAJ + "Reconstruct": [pb.ReconstructTrajectoriesRequest(scene=s, futures=[future_of(s.agents[0])])
                               .SerializeToString() for s in scenes[:3]],
        TRAJ + "GetModelInfo": [pb.GetModelInfoRequest().SerializeToString()],
        IMAGE + "Predict": [pb.PredictImagesRequest(names=pb.AttributeNames(names=["Smiling", "Male"]),
                                                    num_samples=2, seed=3).SerializeToString(),
                            pb.PredictImagesRequest(flags=pb.AttributeFlags(flags=[0.0] * 40), num_samples=1,
                                                    method="prior").SerializeToString()],
        IMAGE + "Reconstruct": [pb.ReconstructImagesRequest(image=face, names=pb.AttributeNames(names=["Smiling"]))
                                .SerializeToString()],
    }


EXTREME_DOUBLES = (float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 5e-324, -0.0, 1e7 + 1)


def extreme_request(path: str, rng: np.random.Generator, data: bytes) -> bytes:
    """A parsed valid request with one field set to an extreme value (numbers, lengths, counts, strings)."""
    from cuae_proto.v1 import predictor_pb2 as pb

    kinds = {"Predict": pb.PredictTrajectoriesRequest, "Reconstruct": pb.ReconstructTrajectoriesRequest}
    if path.startswith(IMAGE):
        msg = (pb.PredictImagesRequest if path.endswith("Predict") else pb.ReconstructImagesRequest).FromString(data)
        choice = int(rng.integers(4))
        if choice == 0 and hasattr(msg, "num_samples"):
            msg.num_samples = [0, 17, 2**31 - 1, -(2**31), 10**6][int(rng.integers(5))]
        elif choice == 1:
            msg.ClearField("names")
            msg.flags.flags.extend([float(rng.choice(EXTREME_DOUBLES))] * int(rng.choice([1, 40, 10_000])))
        elif choice == 2:
            msg.names.names.extend(["z" * int(rng.choice([1, 20_000]))] * int(rng.choice([1, 1000])))
        elif hasattr(msg, "image"):
            msg.image = bytes(rng.integers(0, 256, int(rng.integers(1, 2048)), dtype=np.uint8))
        else:
            msg.method = "x" * 20_000
        return msg.SerializeToString()
    name = path.rsplit("/", 1)[1]
    if name not in kinds:
        return data + bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
    msg = kinds[name].FromString(data)
    scene = msg.scene
    choice = int(rng.integers(6))
    if choice == 0:  # one number of one state
        agent = scene.agents[int(rng.integers(len(scene.agents)))]
        state = agent.states[int(rng.integers(len(agent.states)))]
        setattr(state, str(rng.choice(["t_s", "x_m", "y_m", "heading_rad", "speed_mps"])),
                float(rng.choice(EXTREME_DOUBLES)))
    elif choice == 1:  # agent size
        setattr(scene.agents[0], str(rng.choice(["length_m", "width_m"])), float(rng.choice(EXTREME_DOUBLES)))
    elif choice == 2:  # huge strings
        field = str(rng.choice(["scene_id", "target", "agent_id", "type", "map_id"]))
        text = "x" * int(rng.choice([1000, 20_000]))
        if field == "scene_id":
            scene.scene_id = text
        elif field == "target":
            scene.target_ids.append(text)
        elif field == "agent_id":
            scene.agents[0].agent_id = text
        elif field == "type":
            scene.agents[0].agent_type = text
        else:
            scene.map.map_id = text
    elif choice == 3:  # counts beyond the limits
        what = int(rng.integers(3))
        if what == 0:
            for k in range(300):
                scene.agents.add().CopyFrom(scene.agents[0])
                scene.agents[-1].agent_id = f"dup{k}"
        elif what == 1:
            scene.target_ids.extend([f"t{k}" for k in range(100)])
        else:
            scene.agents[0].states.extend([scene.agents[0].states[0]] * 200)
    elif choice == 4:  # header extremes
        scene.header.stamp_ns = [-(2**63), 2**63 - 1][int(rng.integers(2))]
        scene.header.seq = [0, 2**64 - 1][int(rng.integers(2))]
    else:  # an empty or removed part
        part = int(rng.integers(3))
        if part == 0:
            del scene.agents[:]
        elif part == 1:
            msg.ClearField("scene")
        else:
            del scene.agents[0].states[:]
    return msg.SerializeToString()


def mutate(path: str, data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    kind = str(rng.choice(["bitflip", "truncate", "random", "extreme", "splice"], p=[0.35, 0.2, 0.15, 0.2, 0.1]))
    if kind == "bitflip":
        buf = bytearray(data)
        for _ in range(int(rng.integers(1, 9))):
            if buf:
                i = int(rng.integers(len(buf)))
                buf[i] ^= 1 << int(rng.integers(8))
        return kind, bytes(buf)
    if kind == "truncate":
        return kind, data[: int(rng.integers(0, max(1, len(data))))]
    if kind == "random":
        return kind, bytes(rng.integers(0, 256, int(rng.integers(0, 512)), dtype=np.uint8))
    if kind == "extreme":
        return kind, extreme_request(path, rng, data)
    cut = int(rng.integers(0, max(1, len(data))))
    return kind, data[:cut] + data[cut // 2:]  # a duplicated middle: repeated fields, broken lengths


# ---------------------------------------------------------------- phase: fuzz


async def fuzz(target: str, n: int, seed: int, concurrency: int = 16) -> dict[str, Any]:
    import grpc

    from service.settings import Settings

    max_message_bytes = Settings().max_message_bytes
    seeds = seed_requests()
    paths = sorted(seeds)
    rng = np.random.default_rng(seed)
    codes: Counter[str] = Counter()
    oversized: Counter[str] = Counter()  # beyond the server's message limit: refused by gRPC itself, uncounted
    by_rpc: dict[str, Counter[str]] = {p: Counter() for p in paths}
    by_kind: dict[str, Counter[str]] = {}
    slowest_s = 0.0
    next_i = 0
    started = time.perf_counter()
    async with grpc.aio.insecure_channel(target, options=[("grpc.max_receive_message_length", 64 << 20)]) as ch:
        calls = {p: ch.unary_unary(p) for p in paths}

        async def worker() -> None:
            nonlocal next_i, slowest_s
            while next_i < n:
                next_i += 1
                path = paths[int(rng.integers(len(paths)))]
                base = seeds[path][int(rng.integers(len(seeds[path])))]
                kind, data = mutate(path, base, rng)
                t = time.perf_counter()
                try:
                    await calls[path](data, timeout=30)
                    code = "OK"
                except grpc.aio.AioRpcError as exc:
                    code = exc.code().name
                slowest_s = max(slowest_s, time.perf_counter() - t)
                if len(data) > max_message_bytes:
                    oversized[code] += 1
                codes[code] += 1
                by_rpc[path][code] += 1
                by_kind.setdefault(kind, Counter())[code] += 1

        await asyncio.gather(*(worker() for _ in range(concurrency)))
    wall = time.perf_counter() - started
    return {"requests": sum(codes.values()), "by_code": dict(codes), "unknown": codes.get("UNKNOWN", 0),
            "internal": codes.get("INTERNAL", 0), "oversized_by_code": dict(oversized),
            "oversized": sum(oversized.values()), "by_rpc": {p.strip("/"): dict(c) for p, c in by_rpc.items()},
            "by_mutation": {k: dict(c) for k, c in by_kind.items()}, "slowest_ms": slowest_s * 1e3,
            "wall_s": wall, "per_s": sum(codes.values()) / wall}


# ---------------------------------------------------------------- phase: overload


def pct_ms(lat_s: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(lat_s) * 1e3, q)) if lat_s else None


async def capacity(target: str, requests: list[bytes], clients: int, duration_s: float) -> dict[str, Any]:
    """Closed loop without deadlines: the saturated OK/s."""
    import grpc

    lat: list[float] = []
    errors: Counter[str] = Counter()
    async with grpc.aio.insecure_channel(target) as ch:
        call = ch.unary_unary(TRAJ + "Predict")
        for r in requests[:4]:
            await call(r, timeout=60)
        stop_at = time.perf_counter() + duration_s

        async def worker(k: int) -> None:
            i = k
            while time.perf_counter() < stop_at:
                t = time.perf_counter()
                try:
                    await call(requests[i % len(requests)], timeout=60)
                    lat.append(time.perf_counter() - t)
                except grpc.aio.AioRpcError as exc:
                    errors[exc.code().name] += 1
                i += clients

        start = time.perf_counter()
        await asyncio.gather(*(worker(k) for k in range(clients)))
        wall = time.perf_counter() - start
    return {"clients": clients, "ok": len(lat), "ok_per_s": len(lat) / wall, "errors": dict(errors),
            "p50_ms": pct_ms(lat, 50), "p99_ms": pct_ms(lat, 99)}


async def open_loop(target: str, requests: list[bytes], rate_per_s: float, duration_s: float, deadline_s: float,
                    seed: int, max_outstanding: int = 4000) -> dict[str, Any]:
    """Poisson arrivals at `rate_per_s`, each with a deadline; latency of OK requests from the scheduled arrival."""
    import grpc

    rng = np.random.default_rng(seed)
    arrivals = np.cumsum(rng.exponential(1.0 / rate_per_s, size=int(rate_per_s * duration_s * 1.3) + 10))
    arrivals = arrivals[arrivals < duration_s]
    codes: Counter[str] = Counter()
    ok_lat: list[float] = []
    outstanding = 0
    async with grpc.aio.insecure_channel(target) as ch:
        call = ch.unary_unary(TRAJ + "Predict")
        await call(requests[0], timeout=60)
        start = time.perf_counter()

        async def one(i: int, at: float) -> None:
            nonlocal outstanding
            outstanding += 1
            try:
                await call(requests[i % len(requests)], timeout=deadline_s)
                codes["OK"] += 1
                ok_lat.append(time.perf_counter() - (start + at))
            except grpc.aio.AioRpcError as exc:
                codes[exc.code().name] += 1
            finally:
                outstanding -= 1

        tasks = []
        for i, at in enumerate(arrivals):
            delay = start + float(at) - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            if outstanding >= max_outstanding:
                codes["client_shed"] += 1
                continue
            tasks.append(asyncio.create_task(one(i, float(at))))
        await asyncio.gather(*tasks)
        wall = max(duration_s, time.perf_counter() - start)
    return {"offered_per_s": rate_per_s, "sent": len(arrivals), "by_code": dict(codes),
            "ok_per_s": codes["OK"] / wall, "p50_admitted_ms": pct_ms(ok_lat, 50),
            "p99_admitted_ms": pct_ms(ok_lat, 99), "deadline_ms": deadline_s * 1e3}


async def overload(target: str, duration_s: float, short_deadline_s: float, factor: float = 4.0) -> dict[str, Any]:
    """Capacity, then 4x its rate twice: with a deadline that requests at capacity meet (2 x their p99: the
    headline goodput) and with the planner's short deadline of the issue (50 ms)."""
    from cuae_proto.v1 import predictor_pb2 as pb

    requests = [pb.PredictTrajectoriesRequest(scene=make_scene(100 + i)).SerializeToString() for i in range(64)]
    cap = await capacity(target, requests, clients=32, duration_s=duration_s)
    deadline_s = 2.0 * cap["p99_ms"] / 1e3
    over = await open_loop(target, requests, factor * cap["ok_per_s"], duration_s, deadline_s, seed=4)
    short = await open_loop(target, requests, factor * cap["ok_per_s"], duration_s, short_deadline_s, seed=5)
    return {"capacity": cap, "at_4x": over, "at_4x_short_deadline": short, "factor": factor,
            "goodput_ratio": over["ok_per_s"] / cap["ok_per_s"], "p99_admitted_ms": over["p99_admitted_ms"],
            "deadline_ms": deadline_s * 1e3, "short_deadline_goodput_ratio": short["ok_per_s"] / cap["ok_per_s"],
            "short_deadline_ms": short_deadline_s * 1e3}


# ---------------------------------------------------------------- phase: event-loop stalls under hostile input


class Probe:
    """Health Check every `period_s` on its own channel; latencies tagged with the current case."""

    def __init__(self, target: str, period_s: float = 0.01):
        self.target, self.period_s = target, period_s
        self.case = "idle"
        self.lat: dict[str, list[float]] = {}
        self.failures: Counter[str] = Counter()
        self._stop = asyncio.Event()

    async def run(self) -> None:
        import grpc
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        async with grpc.aio.insecure_channel(self.target) as ch:
            stub = health_pb2_grpc.HealthStub(ch)
            while not self._stop.is_set():
                t = time.perf_counter()
                try:
                    await stub.Check(health_pb2.HealthCheckRequest(), timeout=30)
                    self.lat.setdefault(self.case, []).append(time.perf_counter() - t)
                except grpc.aio.AioRpcError as exc:
                    self.failures[f"{self.case}:{exc.code().name}"] += 1
                await asyncio.sleep(self.period_s)

    def stop(self) -> None:
        self._stop.set()


def big_inline_map(mb: float):
    """An InlineMap of about `mb` MB on the wire: 2,048 polylines of equal length."""
    from cuae_proto.v1 import predictor_pb2 as pb

    points = max(2, int(mb * 1e6 / 2048 / 22))
    inline = pb.InlineMap()
    xs = np.linspace(-500, 500, points)
    for j in range(2048):
        line = inline.polylines.add(type="solid")
        y = float(j % 200)
        for x in xs:
            line.points.add(x_m=float(x), y_m=y)
    return inline


async def hostile(ready: dict[str, int], server_pid: int, quick: bool) -> dict[str, Any]:
    import grpc
    import httpx
    from cuae_proto.v1 import predictor_pb2 as pb
    from google.protobuf import json_format
    from PIL import Image

    target = f"127.0.0.1:{ready['grpc_port']}"
    rest = f"http://127.0.0.1:{ready['rest_port']}"
    probe = Probe(target)
    probe_task = asyncio.create_task(probe.run())
    cases: dict[str, dict[str, Any]] = {}
    scene_json = json_format.MessageToDict(make_scene(7), preserving_proto_field_name=True)

    async def case(name: str, fn, repeats: int = 1, clients: int = 1) -> None:
        probe.case = name
        before = time.perf_counter()
        rss0 = rss_mb(server_pid)
        results = await asyncio.gather(*(fn(k) for k in range(repeats * clients)))
        await asyncio.sleep(0.05)  # a few probes after the last answer
        lat = probe.lat.get(name, [])
        cases[name] = {"results": dict(Counter(r[0] for r in results)), "answer_bytes_max": max(r[1] for r in results),
                       "wall_s": time.perf_counter() - before, "probe_max_ms": pct_ms(lat, 100),
                       "probe_p50_ms": pct_ms(lat, 50), "probes": len(lat), "rss_before_mb": rss0,
                       "rss_after_mb": rss_mb(server_pid)}
        lag = loop_lag_max_s(scrape(ready["metrics_port"]))  # the server's worst lag so far (it only grows)
        cases[name]["server_lag_max_so_far_ms"] = None if lag is None else lag * 1e3
        probe.case = "idle"
        print(f"  {name}: {cases[name]['results']} probe max {cases[name]['probe_max_ms']} ms, server lag max so far "
              f"{cases[name]['server_lag_max_so_far_ms']} ms", flush=True)

    await asyncio.sleep(0.3)  # idle baseline
    async with grpc.aio.insecure_channel(target, options=[("grpc.max_send_message_length", 64 << 20),
                                                          ("grpc.max_receive_message_length", 64 << 20)]) as ch, \
            httpx.AsyncClient(timeout=120) as http:
        image_rec = ch.unary_unary(IMAGE + "Reconstruct")
        traj_pred = ch.unary_unary(TRAJ + "Predict")

        async def grpc_call(call, data: bytes) -> tuple[str, int]:
            try:
                return "OK", len(await call(data, timeout=120))
            except grpc.aio.AioRpcError as exc:
                return exc.code().name, len(exc.details() or "")

        async def post(path: str, content: bytes, headers: dict[str, str] | None = None) -> tuple[str, int]:
            r = await http.post(rest + path, content=content,
                                headers={"content-type": "application/json", **(headers or {})})
            return str(r.status_code), len(r.content)

        bomb = png_bytes(Image.new("L", (4096, 4096)), optimize=True)
        bomb_req = pb.ReconstructImagesRequest(image=bomb, names=pb.AttributeNames(names=["Smiling"]))
        bomb_bytes = bomb_req.SerializeToString()
        await case("png_bomb_4096x4096", lambda k: grpc_call(image_rec, bomb_bytes), repeats=2 if quick else 5,
                   clients=4)

        agent = scene_json["agents"][0]
        n_agents, huge_mb, name_mb = (2_000, 17, 5) if quick else (20_000, 33, 20)
        many = {"scene": {**scene_json, "agents": [dict(agent, agent_id=str(i)) for i in range(n_agents)]}}
        many_body = json.dumps(many).encode()
        await case(f"rest_{n_agents}_agents", lambda k: post("/v1/trajectory/predict", many_body))
        cases[f"rest_{n_agents}_agents"]["body_mb"] = len(many_body) / 1e6

        huge = b'{"scene": {"scene_id": "' + b"x" * (huge_mb << 20) + b'", "agents": []}}'
        await case(f"rest_{huge_mb}mb_body", lambda k: post("/v1/trajectory/predict", huge))
        huge = b""  # free it

        long_name = {"scene": {**scene_json, "target_ids": ["y" * (name_mb << 20)]}}
        await case(f"rest_{name_mb}mb_name", lambda k: post("/v1/trajectory/predict", json.dumps(long_name).encode()))
        short_name = {"scene": {**scene_json, "target_ids": ["y" * 1_000_000]}}
        await case("rest_1mb_name", lambda k: post("/v1/trajectory/predict", json.dumps(short_name).encode()))

        scene = make_scene(8)
        scene.target_ids.append("x" * 20_000)
        long_target = pb.PredictTrajectoriesRequest(scene=scene).SerializeToString()
        await case("grpc_20000_char_target", lambda k: grpc_call(traj_pred, long_target))

        img_body = json.dumps({"names": {"names": ["Smiling"]}, "num_samples": "2"}).encode()
        await case("rest_num_samples_string", lambda k: post("/v1/image/predict", img_body))
        body = json.dumps({"scene": scene_json}).encode()
        await case("rest_timeout_nan", lambda k: post("/v1/trajectory/predict", body, {"x-timeout-ms": "nan"}))

        # distinct inline maps (a planner bug or an attacker): conversion cost and the cache's memory
        base = make_scene(9)
        from service.settings import Settings

        limit_mb = Settings().max_message_bytes / 1e6  # the largest request the server admits
        base.map.inline_map.CopyFrom(big_inline_map(min(1.0, 0.85 * limit_mb) if quick else 0.85 * limit_mb))
        n_maps = 3 if quick else 12
        maps = []
        for i in range(n_maps):
            base.map.inline_map.polylines[0].points[0].x_m = 1e-3 * (i + 1)
            maps.append(pb.PredictTrajectoriesRequest(scene=base).SerializeToString())
        map_mb = len(maps[0]) / 1e6
        await case("distinct_inline_maps", lambda k: grpc_call(traj_pred, maps[k]), repeats=n_maps)
        cases["distinct_inline_maps"]["request_mb"] = map_mb
        maps = []  # free them

    probe.stop()
    await probe_task
    idle = probe.lat.get("idle", [])
    return {"cases": cases, "probe_idle_p50_ms": pct_ms(idle, 50),
            "probe_max_ms": max((c["probe_max_ms"] or 0.0) for c in cases.values()),
            "probe_failures": dict(probe.failures)}


# ---------------------------------------------------------------- phase: drain


async def drain_round(target: str, backup: str, proc: subprocess.Popen, clients: int, load_s: float,
                      stats: dict[str, Any]) -> None:
    import grpc
    from cuae_proto.v1 import predictor_pb2 as pb
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    requests = [pb.PredictTrajectoriesRequest(scene=make_scene(200 + i)).SerializeToString() for i in range(32)]
    t: dict[str, float] = {}
    done = asyncio.Event()
    async with grpc.aio.insecure_channel(target) as ch, grpc.aio.insecure_channel(backup) as bch:
        primary, secondary = ch.unary_unary(TRAJ + "Predict"), bch.unary_unary(TRAJ + "Predict")
        state = {"serving": True}

        async def watch() -> None:
            try:
                async for resp in health_pb2_grpc.HealthStub(ch).Watch(health_pb2.HealthCheckRequest(), timeout=120):
                    if resp.status != health_pb2.HealthCheckResponse.SERVING and "sigterm" in t:
                        state["serving"] = False
                        t.setdefault("not_serving", time.perf_counter())
            except grpc.aio.AioRpcError:
                state["serving"] = False
                t.setdefault("watch_ended", time.perf_counter())

        async def worker(k: int) -> None:
            i = k
            while not done.is_set():
                data = requests[i % len(requests)]
                i += clients
                if not state["serving"]:
                    call, where = secondary, "backup"
                else:
                    call, where = primary, "primary"
                try:
                    await call(data, timeout=30)
                    stats["by_code"][f"{where}:OK"] += 1
                    if where == "primary":
                        t["last_primary_answer"] = time.perf_counter()
                except grpc.aio.AioRpcError as exc:
                    code = exc.code().name
                    stats["by_code"][f"{where}:{code}"] += 1
                    if where == "primary" and code == "UNAVAILABLE":  # refused before work: retry elsewhere
                        try:
                            await secondary(data, timeout=30)
                            stats["failed_over"] += 1
                            continue
                        except grpc.aio.AioRpcError as exc2:
                            code = exc2.code().name
                    stats["lost"] += 1
                    stats["lost_codes"][code] += 1

        watcher = asyncio.create_task(watch())
        workers = [asyncio.create_task(worker(k)) for k in range(clients)]
        await asyncio.sleep(load_s)
        t["sigterm"] = time.perf_counter()
        proc.send_signal(signal.SIGTERM)
        while proc.poll() is None and time.perf_counter() - t["sigterm"] < 60:
            await asyncio.sleep(0.005)
        t["exit"] = time.perf_counter()
        await asyncio.sleep(0.3)
        done.set()
        await asyncio.gather(*workers)
        watcher.cancel()
        await asyncio.gather(watcher, return_exceptions=True)
    ms = lambda k: (t[k] - t["sigterm"]) * 1e3 if k in t else None  # noqa: E731
    stats["rounds"].append({"not_serving_after_ms": ms("not_serving"), "watch_ended_after_ms": ms("watch_ended"),
                            "last_primary_answer_after_ms": ms("last_primary_answer"), "exit_after_ms": ms("exit"),
                            "exit_code": proc.returncode})


async def drain(bundles, backup: str, log_dir: Path, rounds: int, clients: int, load_s: float,
                drain_delay_s: float | None) -> dict[str, Any]:
    stats: dict[str, Any] = {"by_code": Counter(), "lost": 0, "lost_codes": Counter(), "failed_over": 0, "rounds": []}
    extra = ["--grace-s", "10"] + (["--drain-delay-s", str(drain_delay_s)] if drain_delay_s is not None else [])
    for r in range(rounds):
        proc, ready = start_server((bundles[0], None), log_dir / f"drain-{r}.log", *extra)
        try:
            await drain_round(f"127.0.0.1:{ready['grpc_port']}", backup, proc, clients, load_s, stats)
        finally:
            stop_server(proc)
        print(f"  drain round {r}: {stats['rounds'][-1]} lost so far {stats['lost']}", flush=True)
    exits = [x["exit_after_ms"] - x["last_primary_answer_after_ms"] for x in stats["rounds"]
             if x["exit_after_ms"] is not None and x["last_primary_answer_after_ms"] is not None]
    return {"lost": stats["lost"], "lost_codes": dict(stats["lost_codes"]), "failed_over": stats["failed_over"],
            "by_code": dict(stats["by_code"]), "rounds": stats["rounds"], "clients": clients,
            "drain_delay_s": drain_delay_s, "grace_s": 10.0,
            "exit_after_last_answer_ms_max": max(exits) if exits else None}


# ---------------------------------------------------------------- phase: soak


async def soak(target: str, pid: int, duration_s: float, clients: int = 8) -> dict[str, Any]:
    import grpc
    from cuae_proto.v1 import predictor_pb2 as pb

    requests = [pb.PredictTrajectoriesRequest(scene=make_scene(300 + i)).SerializeToString() for i in range(64)]
    errors: Counter[str] = Counter()
    ok = 0
    rss: list[tuple[float, float]] = []
    async with grpc.aio.insecure_channel(target) as ch:
        call = ch.unary_unary(TRAJ + "Predict")
        start = time.perf_counter()
        stop_at = start + duration_s

        async def worker(k: int) -> None:
            nonlocal ok
            i = k
            while time.perf_counter() < stop_at:
                try:
                    await call(requests[i % len(requests)], timeout=30)
                    ok += 1
                except grpc.aio.AioRpcError as exc:
                    errors[exc.code().name] += 1
                i += clients

        async def sampler() -> None:
            while time.perf_counter() < stop_at:
                rss.append((time.perf_counter() - start, rss_mb(pid)))
                await asyncio.sleep(max(0.2, duration_s / 100))

        await asyncio.gather(sampler(), *(worker(k) for k in range(clients)))
    settled = [m for s, m in rss if s >= 0.1 * duration_s] or [m for _, m in rss]
    return {"duration_s": duration_s, "clients": clients, "ok": ok, "errors": sum(errors.values()),
            "errors_by_code": dict(errors), "rss_start_mb": settled[0], "rss_end_mb": settled[-1],
            "rss_max_mb": max(settled), "rss_growth_pct": 100.0 * (settled[-1] - settled[0]) / settled[0]}


# ---------------------------------------------------------------- main


async def run_all(args, bundles, log_dir: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    main_log = log_dir / "main.log"
    proc, ready = start_server(bundles, main_log, "--max-queue-size", "4096", rest=True)
    try:
        await run_phases(args, bundles, log_dir, proc, ready, main_log, out)
    finally:
        out["main_server_exit_code"] = stop_server(proc)
        out["tracebacks_in_server_log"] = tracebacks(main_log)
        out["first_traceback"] = first_traceback(main_log)
    return out


async def run_phases(args, bundles, log_dir: Path, proc, ready, main_log: Path, out: dict[str, Any]) -> None:
    target = f"127.0.0.1:{ready['grpc_port']}"
    if "loop" in args.phases:
        print("loop (hostile cases):", flush=True)
        lag0 = loop_lag_max_s(scrape(ready["metrics_port"]))
        out["loop"] = await hostile(ready, proc.pid, args.quick)
        lag = loop_lag_max_s(scrape(ready["metrics_port"]))
        out["loop"]["server_lag_max_ms"] = None if lag is None else lag * 1e3
        out["loop"]["server_lag_max_before_ms"] = None if lag0 is None else lag0 * 1e3
        out["loop"]["source"] = "server event-loop lag monitor" if lag is not None else "client health-Check probe"
        out["loop"]["max_stall_ms"] = out["loop"]["server_lag_max_ms"] if lag is not None \
            else out["loop"]["probe_max_ms"]
    if "fuzz" in args.phases:
        print(f"fuzz ({args.fuzz} requests):", flush=True)
        counted0 = grpc_requests_counted(scrape(ready["metrics_port"]))
        tb0 = tracebacks(main_log)
        rss0 = rss_mb(proc.pid)
        out["fuzz"] = await fuzz(target, args.fuzz, seed=11)
        out["fuzz"]["server_rss_before_mb"], out["fuzz"]["server_rss_after_mb"] = rss0, rss_mb(proc.pid)
        await asyncio.sleep(0.2)
        out["fuzz"]["counted_by_server"] = grpc_requests_counted(scrape(ready["metrics_port"])) - counted0
        # requests beyond the message limit never reach a handler (gRPC answers RESOURCE_EXHAUSTED itself)
        out["fuzz"]["uncounted"] = (out["fuzz"]["requests"] - out["fuzz"]["oversized"]
                                    - out["fuzz"]["counted_by_server"])
        out["fuzz"]["tracebacks_in_server_log"] = tracebacks(main_log) - tb0
        print(f"  {out['fuzz']['by_code']} ({out['fuzz']['per_s']:.0f}/s)", flush=True)
    if "overload" in args.phases:
        print(f"overload ({args.overload_variant}):", flush=True)
        server, over_ready = None, ready
        if args.overload_variant != "tiny":  # a model whose compute dominates, as in production
            from model.trajectory.bundle import make_random_bundle

            bundle = make_random_bundle(log_dir / "overload_bundle", variant=args.overload_variant, seed=0)
            server, over_ready = start_server((bundle, None), log_dir / "overload.log", "--max-queue-size", "4096",
                                              timeout_s=600)
        try:
            before = scrape(over_ready["metrics_port"])
            out["overload"] = await overload(f"127.0.0.1:{over_ready['grpc_port']}", args.overload_s,
                                             args.deadline_ms / 1e3)
            out["overload"]["server_counts"] = counter_deltas(before, scrape(over_ready["metrics_port"]),
                                                              ("cuae_rejected_total", "cuae_dropped_total",
                                                               "cuae_undelivered_answers_total"))
            out["overload"]["variant"] = args.overload_variant
        finally:
            if server is not None:
                stop_server(server)
        print(f"  capacity {out['overload']['capacity']['ok_per_s']:.1f}/s, at 4x {out['overload']['at_4x']}",
              flush=True)
    if "drain" in args.phases:
        print("drain:", flush=True)
        delay = args.drain_delay_s if supports_flag("--drain-delay-s") else None
        out["drain"] = await drain(bundles, target, log_dir, args.drain_rounds, 16, args.drain_load_s, delay)
    if "soak" in args.phases:
        print(f"soak ({args.soak_s} s):", flush=True)
        out["soak"] = await soak(target, proc.pid, args.soak_s)
        out["soak"]["note"] = ("shorter than the issue's 30-minute soak" if args.soak_s < 1800 else "")
        print(f"  {out['soak']}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short settings (about a minute)")
    parser.add_argument("--fuzz", type=int, default=None, help="fuzzed requests (default 100,000; 600 quick)")
    parser.add_argument("--overload-s", type=float, default=None, help="seconds per overload setting")
    parser.add_argument("--deadline-ms", type=float, default=50.0, help="the short overload deadline (the issue's)")
    parser.add_argument("--overload-variant", default=None,
                        help="model of the overload server (default cuae_clusters; tiny with --quick)")
    parser.add_argument("--drain-rounds", type=int, default=None)
    parser.add_argument("--drain-load-s", type=float, default=None, help="load before SIGTERM, per round")
    parser.add_argument("--drain-delay-s", type=float, default=1.0, help="the server's NOT_SERVING delay")
    parser.add_argument("--soak-s", type=float, default=None, help="soak duration (the issue asks for 1800)")
    parser.add_argument("--phases", default="loop,fuzz,overload,drain,soak",
                        help="comma-separated subset of loop,fuzz,overload,drain,soak")
    parser.add_argument("--name", default="serve_faults", help="results file name (benchmarks/results/NAME.json)")
    args = parser.parse_args(argv)
    args.phases = set(args.phases.split(","))
    args.fuzz = args.fuzz or (600 if args.quick else 100_000)
    args.overload_variant = args.overload_variant or ("tiny" if args.quick else "cuae_clusters")
    args.overload_s = args.overload_s or (2.0 if args.quick else 15.0)
    args.drain_rounds = args.drain_rounds or (1 if args.quick else 4)
    args.drain_load_s = args.drain_load_s or (1.0 if args.quick else 2.0)
    args.soak_s = args.soak_s or (3.0 if args.quick else 300.0)

    from model.image.bundle import make_random_image_bundle
    from model.trajectory.bundle import make_random_bundle

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        bundles = (make_random_bundle(root / "traj", variant="tiny", seed=0),
                   make_random_image_bundle(root / "img", seed=0))
        load_before = os.getloadavg()
        result = asyncio.run(run_all(args, bundles, root))
    fz, ov, lp, dr, sk = (result.get(k) for k in ("fuzz", "overload", "loop", "drain", "soak"))
    if None in (fz, ov, lp, dr, sk):  # a subset of the phases: no verdict
        write_result(args.name, {**result, "phases": sorted(args.phases), "quick": args.quick,
                                 "load_average_after": list(os.getloadavg()), "environment": environment()})
        return 0
    result["met"] = {
        "fuzz_unknown_0": fz["unknown"] == 0, "fuzz_internal_0": fz["internal"] == 0,
        "fuzz_all_counted": fz["uncounted"] == 0, "fuzz_no_tracebacks": fz["tracebacks_in_server_log"] == 0,
        "drain_lost_0": dr["lost"] == 0, "overload_goodput_ratio_ge_0.8": ov["goodput_ratio"] >= 0.8,
        "loop_max_stall_ms_le_100": lp["max_stall_ms"] is not None and lp["max_stall_ms"] <= 100.0,
        "soak_errors_0": sk["errors"] == 0, "soak_rss_growth_lt_2pct": sk["rss_growth_pct"] < 2.0,
    }
    write_result(args.name, {
        **result, "quick": args.quick, "variant": "tiny", "fuzz_requests": args.fuzz, "cpu_count": os.cpu_count(),
        "load_average_before": list(load_before), "load_average_after": list(os.getloadavg()),
        "wall_s": time.perf_counter() - t0, "environment": environment(),
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
