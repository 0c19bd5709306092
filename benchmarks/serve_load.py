"""Load test of the gRPC service on loopback vs the model's bare forward, all in one run on one bundle.

`python -m benchmarks.serve_load [--quick] [--variant cuae_clusters] [--name serve_load]`

Measures, side by side:
 - bare: TrajectoryPredictor.predict on pre-built batches of 1..64 targets (the compute limit; no transport);
 - served, batching on and off (two `python -m cuae_cli serve` subprocesses in turn): closed-loop concurrency sweep
   (C clients each sending the next request when the last returned) and open-loop Poisson arrivals (latency from
   the scheduled arrival, so no coordinated omission), one target per request, real gRPC over 127.0.0.1.
Reports throughput (targets/s) and p50/p90/p99 latency per setting, the server's reported batch sizes and
queue/compute split, and the headline ratios `served_vs_bare_at_64` (served with batching at 64 clients over the
bare forward at batch 64), `batching_gain_at_64` (batching on over off at 64 clients) and the single-target
p50 against its bare forward (`single_p50_ms` <= 1.2 x `bare_single_ms` + 1 ms is the target).
Server and bare forward use the same torch thread count (--threads); the bare forward runs before, between (after
the batching-on server) and after the load, and the fastest pass is the reference. On a shared CPU the absolute
figures move with the load, so the run also reports `served_vs_adjacent_bare_at_64` (against the mean of the two
bare passes right before and after the batching-on server) and, per response, the client latency minus the
server-reported compute time (`overhead_ms_p50`: transport, conversion, feature building and queueing), which does
not depend on how fast the forward happened to be. Weights are random-init (speed does not depend on training).
With the PyTriton venv present (`bash benchmarks/triton_setup.sh`; `--no-triton` skips it), NVIDIA Triton (PyTriton
0.7, dynamic batching, the project's own conversion and model in its bound function: benchmarks/triton_side.py)
serves the same bundle and requests next to cuae servers, interleaved per client count (1, 8, 64; its load client
is tritonclient's asyncio gRPC in its own process). cuae runs in several configurations (`--configs`,
COMPUTE:BATCH[:PIN]: the forwards on a thread or in a compute process, service.compute_process; the batch bound; the
compute process's CPU split, service.cpu_pinning) and Triton with several dynamic-batching bounds
(`--triton-batches`), each unpinned and with the same CPU split as cuae's (`--triton-pins`: the bound function's
process on the model's CPU, tritonserver on the rest); `vs_triton.<clients>.throughput_ratio` is the first configuration
(`cuae serve`'s defaults) over the best Triton configuration at that client count, `.configs.<name>` gives every
configuration's ratio, with `p99_ratio` and whether every first response's modes are bit-identical.
`--float64-network` repeats it with Triton serving the float64 network (`vs_triton_float64_network`, what cuae
served before its float32 path). The server and the
bare forward run the float32 network (Settings.precision "auto" on CPU); a float64 bare pass right after the last
float32 one gives `float32_speedup_at_64` / `_at_1`.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import environment, write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "proto"))


def make_scene(seed: int, n_agents: int = 8, n_lines: int = 8, prefix: str = "load"):
    """One target (a0) among neighbours on a few lanes (seeded); scene_id `<prefix>-<seed>`."""
    from cuae_proto.v1 import predictor_pb2 as pb

    rng = np.random.default_rng(seed)
    scene = pb.Scene(header=pb.Header(seq=seed), scene_id=f"{prefix}-{seed}", target_ids=["a0"])
    for i in range(n_agents):
        x0, y0, v, h = rng.uniform(-30, 30), rng.uniform(-8, 8), rng.uniform(3, 15), rng.normal(0, 0.1)
        states = [pb.AgentState(t_s=round(-0.1 * k, 6), x_m=x0 - v * 0.1 * k * np.cos(h),
                                y_m=y0 - v * 0.1 * k * np.sin(h), heading_rad=h, speed_mps=v) for k in range(10)]
        scene.agents.append(pb.Agent(agent_id=f"a{i}", agent_type="car", length_m=4.5, width_m=1.8, states=states))
    for j in range(n_lines):
        pts = [pb.Point2(x_m=float(x), y_m=-14 + 4.0 * j) for x in np.linspace(-60, 60, 30)]
        scene.map.inline_map.polylines.append(pb.Polyline(type="solid" if j % 2 else "dashed", points=pts))
    return scene


def percentiles_ms(lat_s: list[float]) -> dict[str, float]:
    if not lat_s:
        return {"p50_ms": float("nan"), "p90_ms": float("nan"), "p99_ms": float("nan")}
    a = np.asarray(lat_s) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99))}


def bare_forward(bundle: Path, scenes, sizes: list[int], min_s: float, precision: str = "auto"
                 ) -> dict[str, dict[str, float]]:
    """targets/s and ms per batch of the predictor alone, on the bucket the server would use (`precision`
    "auto": what the server runs)."""
    import torch
    from cuae_proto.v1 import predictor_pb2 as pb

    from model.trajectory.bundle import load_bundle
    from service.batching import choose_bucket, make_buckets, stack_requests
    from service.convert import trajectory_request_from_proto
    from service.predictor import Predictor, trajectory_precision
    from service.settings import Settings

    settings = Settings(precision=precision)
    model = load_bundle(bundle, precision=trajectory_precision(settings, "cpu"))
    pred = Predictor(settings, model)
    arrays = [pred.build_arrays(trajectory_request_from_proto(pb.PredictTrajectoriesRequest(scene=s),
                                                              model.sample_config, {}, settings)) for s in scenes]
    sc = model.sample_config
    buckets = make_buckets(settings.neighbour_buckets, settings.polyline_buckets, sc.max_neighbours, sc.max_segments)
    out = {}
    for B in sizes:
        reqs = arrays[:B]
        bucket = max(choose_bucket(a, buckets) for a in reqs)
        batch, _ = stack_requests(reqs, bucket)
        with torch.no_grad():
            model.predict(batch)  # warm
            times = []
            start = time.perf_counter()
            while not times or time.perf_counter() - start < min_s:
                t = time.perf_counter()
                model.predict(batch)
                times.append(time.perf_counter() - t)
        per_batch = float(np.median(times))
        out[str(B)] = {"ms_per_batch": per_batch * 1e3, "targets_per_s": B / per_batch, "reps": len(times),
                       "bucket": bucket.name}
        print(f"bare B={B:3d} ({model.precision}): {per_batch * 1e3:8.1f} ms/batch  {B / per_batch:8.1f} targets/s",
              flush=True)
    pred._executor.shutdown()
    return out


def start_server(bundle: Path, threads: int, batching: bool, config: ServerConfig | None = None
                 ) -> tuple[subprocess.Popen, int]:
    config = config or ServerConfig()
    cmd = [sys.executable, "-m", "cuae_cli", "serve", "--trajectory-bundle", str(bundle), "--grpc-port", "0",
           "--metrics-port", "0", "--torch-threads", str(threads), "--max-batch-size", str(config.max_batch_size),
           "--max-queue-size", "100000", "--compute", config.compute, "--pin-cpus", config.pin_cpus,
           "--log-level", "WARNING"]
    if not batching:
        cmd.append("--no-batching")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto")])}
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    line = proc.stdout.readline()
    try:
        return proc, int(json.loads(line)["grpc_port"])
    except (json.JSONDecodeError, KeyError) as exc:
        proc.kill()
        raise RuntimeError(f"server did not start: {line!r}") from exc


TRITON_VENV = REPO / ".venv-triton"  # bash benchmarks/triton_setup.sh


def start_triton(bundle: Path, threads: int, precision: str = "auto", max_batch_size: int = 64,
                 pin_cpus: str = "off", timeout_s: float = 300.0) -> tuple[subprocess.Popen, int]:
    """benchmarks/triton_side.py serve under the PyTriton venv; Triton's own log shares stdout, so the ready line
    is looked for among its lines."""
    import select

    cmd = [str(TRITON_VENV / "bin" / "python"), str(REPO / "benchmarks" / "triton_side.py"), "serve", "--bundle",
           str(bundle), "--threads", str(threads), "--precision", precision, "--max-batch-size", str(max_batch_size),
           "--pin-cpus", pin_cpus]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto")])}
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        line = proc.stdout.readline() if ready else ""
        if line.startswith('{"event": "ready"'):
            return proc, int(json.loads(line)["grpc_port"])
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise RuntimeError("Triton did not start (run `bash benchmarks/triton_setup.sh` first)")


def triton_load(port: int, requests_file: Path, clients: int, duration_s: float) -> dict:
    cmd = [str(TRITON_VENV / "bin" / "python"), str(REPO / "benchmarks" / "triton_side.py"), "load", "--port",
           str(port), "--clients", str(clients), "--duration-s", str(duration_s), "--requests", str(requests_file)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "proto")])}
    out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env, timeout=duration_s + 600)
    if out.returncode != 0:
        raise RuntimeError(f"Triton load failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


async def cuae_closed(port: int, scenes, clients: int, duration_s: float) -> tuple[dict, bytes]:
    """serve_load's closed loop against a cuae server, plus the response to the first request (for the bit check)."""
    import grpc
    from cuae_proto.v1 import predictor_pb2 as pb
    from cuae_proto.v1 import predictor_pb2_grpc as pb_grpc

    requests = [pb.PredictTrajectoriesRequest(scene=s) for s in scenes]
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = pb_grpc.TrajectoryPredictorStub(channel)
        first = await stub.Predict(requests[0], timeout=300)
        for r in requests[1:4]:
            await stub.Predict(r, timeout=300)
        return await closed_loop(stub, requests, clients, duration_s), first.SerializeToString()


@dataclasses.dataclass(frozen=True)
class ServerConfig:
    """One cuae server configuration of the Triton comparison (`cuae serve --compute C --max-batch-size B
    --pin-cpus P`)."""

    compute: str = "process"  # the defaults of `cuae serve`
    max_batch_size: int = 64
    pin_cpus: str = "auto"

    @property
    def name(self) -> str:
        unpinned = self.compute == "process" and self.pin_cpus == "off"
        return f"{self.compute}_b{self.max_batch_size}" + ("_unpinned" if unpinned else "")

    @classmethod
    def parse(cls, text: str) -> ServerConfig:
        compute, batch, pin = (text.split(":") + ["", ""])[:3]
        return cls(compute, int(batch or 64), pin or "auto")


# cuae serve's defaults first
DEFAULT_CONFIGS = (ServerConfig("process", 64), ServerConfig("process", 64, "off"), ServerConfig("thread", 64))


def vs_triton(bundle: Path, scenes, threads: int, clients: list[int], duration_s: float, tmp: Path,
              triton_precision: str = "auto", configs: tuple[ServerConfig, ...] = (ServerConfig(),),
              triton_batches: tuple[int, ...] = (64,), repeats: int = 1, triton_pins: tuple[str, ...] = ("off",)
              ) -> dict:
    """cuae (its default precision, each of `configs`) and Triton (`triton_precision`: "auto" = the same model as
    cuae's; dynamic batching up to each of `triton_batches`, each unpinned and/or with cuae's CPU split as
    `triton_pins` say: triton_side.pin_like_cuae) side by side on the same bundle and requests: every
    server up at once, and per client count `repeats` rounds in which every server takes the load in turn. Each
    server's figures are the medians over its rounds (this box's throughput drifts by 10-15 % between minutes);
    the headline `throughput_ratio` is the first configuration (cuae's defaults) over the best Triton configuration
    at that client count, and `round_ratios` the same ratio within each round."""
    from cuae_proto.v1 import predictor_pb2 as pb

    from benchmarks.triton_side import write_requests

    requests_file = tmp / "triton_requests.bin"
    write_requests(requests_file, [pb.PredictTrajectoriesRequest(scene=s).SerializeToString() for s in scenes])
    procs, cuae_ports, triton_ports = [], {}, {}
    out: dict = {"triton_precision": triton_precision, "cuae_configs": [c.name for c in configs],
                 "triton_max_batch_sizes": list(triton_batches), "triton_pins": list(triton_pins), "repeats": repeats,
                 "seconds_per_run": duration_s}
    try:
        for cfg in configs:
            proc, cuae_ports[cfg.name] = start_server(bundle, threads, True, cfg)
            procs.append(proc)
        for b in triton_batches:
            for pin in triton_pins:
                name = f"b{b}" + ("_pinned" if pin == "auto" else "")
                proc, triton_ports[name] = start_triton(bundle, threads, triton_precision, b, pin)
                procs.append(proc)
        for c in clients:
            cuae_runs: dict[str, list[dict]] = {name: [] for name in cuae_ports}
            triton_runs: dict[str, list[dict]] = {name: [] for name in triton_ports}
            firsts = []
            for _ in range(repeats):
                for name, port in cuae_ports.items():
                    r, first = asyncio.run(cuae_closed(port, scenes, c, duration_s))
                    cuae_runs[name].append(r)
                    firsts.append(pb.PredictTrajectoriesResponse.FromString(first))
                for name, port in triton_ports.items():
                    r = triton_load(port, requests_file, c, duration_s)
                    triton_runs[name].append(r)
                    firsts.append(pb.PredictTrajectoriesResponse.FromString(bytes.fromhex(r.pop("first_response_hex"))))
            out[str(c)] = _compare_runs(cuae_runs, triton_runs, configs[0].name, firsts)
            row = out[str(c)]
            line = "  ".join(f"{n} {r['targets_per_s']:6.1f} (x{r['throughput_ratio']:.2f}, p99 {r['p99_ms']:.0f})"
                             for n, r in row["configs"].items())
            tline = "  ".join(f"{n} {r['targets_per_s']:6.1f} (p99 {r['p99_ms']:.0f})"
                              for n, r in row["triton_configs"].items())
            print(f"  C={c:3d}: {line} | {tline} targets/s (medians of {repeats}); rounds x "
                  f"{', '.join(f'{x:.2f}' for x in row['round_ratios'])}; bit-identical "
                  f"{row['outputs_bit_identical']}", flush=True)
    finally:
        for proc in procs:
            stop_server(proc)
    return out


def _median_run(runs: list[dict]) -> dict:
    """Per-key medians of a server's rounds (latencies and throughput), with the rounds' throughputs kept."""
    keys = [k for k, v in runs[0].items() if isinstance(v, int | float)]
    med = {k: float(np.median([r[k] for r in runs])) for k in keys}
    return med | {"round_targets_per_s": [r["targets_per_s"] for r in runs]}


def _compare_runs(cuae_runs: dict[str, list[dict]], triton_runs: dict[str, list[dict]], head: str,
                  firsts: list) -> dict:
    cuae = {n: _median_run(r) for n, r in cuae_runs.items()}
    tri = {n: _median_run(r) for n, r in triton_runs.items()}
    best_t = max(tri, key=lambda k: tri[k]["targets_per_s"])
    agents = [[a.SerializeToString() for a in f.agents] for f in firsts]
    best_rounds = [max(rs) for rs in zip(*(t["round_targets_per_s"] for t in tri.values()), strict=True)]
    return {
        "cuae": cuae[head], "triton": tri[best_t], "triton_best": best_t,
        "outputs_bit_identical": all(a == agents[0] for a in agents),
        "throughput_ratio": cuae[head]["targets_per_s"] / tri[best_t]["targets_per_s"],
        "p99_ratio": cuae[head]["p99_ms"] / tri[best_t]["p99_ms"],
        "round_ratios": [a / b for a, b in zip(cuae[head]["round_targets_per_s"], best_rounds, strict=True)],
        "configs": {n: r | {"throughput_ratio": r["targets_per_s"] / tri[best_t]["targets_per_s"],
                            "p99_ratio": r["p99_ms"] / tri[best_t]["p99_ms"]} for n, r in cuae.items()},
        "triton_configs": tri,
    }


def stop_server(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()


async def closed_loop(stub, requests, clients: int, duration_s: float) -> dict[str, float]:
    lat, batch, queue_us, compute_us, overhead = [], [], [], [], []
    stop_at = time.perf_counter() + duration_s

    async def worker(k: int) -> None:
        i = k
        while time.perf_counter() < stop_at:
            t = time.perf_counter()
            resp = await stub.Predict(requests[i % len(requests)], timeout=120)
            lat.append(time.perf_counter() - t)
            overhead.append(lat[-1] - resp.timing.compute_us / 1e6)  # transport + conversion + queue
            batch.append(resp.timing.batch_size)
            queue_us.append(resp.timing.queue_us)
            compute_us.append(resp.timing.compute_us)
            i += clients

    start = time.perf_counter()
    await asyncio.gather(*(worker(k) for k in range(clients)))
    elapsed = time.perf_counter() - start
    return {"clients": clients, "requests": len(lat), "targets_per_s": len(lat) / elapsed, **percentiles_ms(lat),
            "mean_batch_size": float(np.mean(batch)), "queue_ms_p50": float(np.median(queue_us)) / 1e3,
            "compute_ms_p50": float(np.median(compute_us)) / 1e3,
            "overhead_ms_p50": float(np.median(overhead)) * 1e3}


async def open_loop(stub, requests, rate_per_s: float, duration_s: float, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    gaps = rng.exponential(1.0 / rate_per_s, size=max(1, int(rate_per_s * duration_s * 1.5) + 10))
    arrivals = np.cumsum(gaps)
    arrivals = arrivals[arrivals < duration_s]
    import grpc

    lat: list[float] = []
    refused: list[float] = []  # RESOURCE_EXHAUSTED: the server's admission bound (an offered rate above capacity)
    start = time.perf_counter()

    async def one(i: int, at: float) -> None:
        delay = start + at - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        try:
            await stub.Predict(requests[i % len(requests)], timeout=120)
        except grpc.aio.AioRpcError as exc:
            if exc.code() != grpc.StatusCode.RESOURCE_EXHAUSTED:
                raise
            refused.append(time.perf_counter() - (start + at))
            return
        lat.append(time.perf_counter() - (start + at))  # from the scheduled arrival

    await asyncio.gather(*(one(i, float(a)) for i, a in enumerate(arrivals)))
    elapsed = time.perf_counter() - start
    return {"offered_per_s": rate_per_s, "requests": len(lat), "targets_per_s": len(lat) / elapsed,
            "refused": len(refused), **percentiles_ms(lat)}


async def served(port: int, scenes, concurrency: list[int], rates: list[float], duration_s: float) -> dict:
    import grpc
    from cuae_proto.v1 import predictor_pb2 as pb
    from cuae_proto.v1 import predictor_pb2_grpc as pb_grpc

    requests = [pb.PredictTrajectoriesRequest(scene=s) for s in scenes]
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = pb_grpc.TrajectoryPredictorStub(channel)
        for r in requests[:4]:
            await stub.Predict(r, timeout=120)  # connection + first-call warm-up
        closed = {}
        for c in concurrency:
            closed[str(c)] = res = await closed_loop(stub, requests, c, duration_s)
            print(f"  closed C={c:3d}: {res['targets_per_s']:8.1f} targets/s  p50 {res['p50_ms']:7.1f} ms  "
                  f"p99 {res['p99_ms']:7.1f} ms  batch {res['mean_batch_size']:5.1f}", flush=True)
        opened = {}
        for rate in rates:
            opened[f"{rate:.1f}"] = res = await open_loop(stub, requests, rate, duration_s, seed=int(rate * 10))
            print(f"  open {rate:6.1f}/s: {res['targets_per_s']:8.1f} targets/s  p50 {res['p50_ms']:7.1f} ms  "
                  f"p99 {res['p99_ms']:7.1f} ms  refused {res['refused']}", flush=True)
    return {"closed_loop": closed, "open_loop": opened}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short settings (under a minute)")
    parser.add_argument("--variant", default=None,
                        help="model variant, random-init weights (default: cuae_clusters; tiny with --quick)")
    parser.add_argument("--name", default="serve_load", help="results file name (benchmarks/results/NAME.json)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the server and the bare forward")
    parser.add_argument("--duration-s", type=float, default=None, help="seconds per load setting")
    parser.add_argument("--no-triton", dest="triton", action="store_false",
                        help="skip the side-by-side with NVIDIA Triton (PyTriton venv: benchmarks/triton_setup.sh)")
    parser.add_argument("--configs", nargs="+", type=ServerConfig.parse, default=None,
                        help="cuae server configurations against Triton, COMPUTE:MAX_BATCH[:PIN_CPUS] (first = the "
                             "headline); default process:64 (cuae serve's defaults) process:64:off thread:64")
    parser.add_argument("--repeats", type=int, default=0,
                        help="rounds per client count against Triton, every server in turn (0: 3; --quick: 1)")
    parser.add_argument("--triton-duration-s", type=float, default=0.0,
                        help="seconds per run against Triton (0: 15; --quick: 2)")
    parser.add_argument("--float64-network", action="store_true",
                        help="also compare with Triton serving the float64 network (what cuae served before)")
    parser.add_argument("--triton-batches", nargs="+", type=int, default=None,
                        help="Triton max_batch_size values tried (default 64 16; --quick: 64)")
    parser.add_argument("--triton-pins", nargs="+", choices=("off", "auto"), default=None,
                        help="Triton unpinned (off) and/or with cuae's CPU split (auto); default both (--quick: off)")
    args = parser.parse_args(argv)
    import torch

    from model.trajectory.bundle import make_random_bundle

    torch.set_num_threads(args.threads)
    args.variant = args.variant or ("tiny" if args.quick else "cuae_clusters")
    duration = args.duration_s or (2.0 if args.quick else 30.0)
    concurrency = [1, 64] if args.quick else [1, 4, 16, 64]
    sizes = [1, 64] if args.quick else [1, 4, 16, 64]
    scenes = [make_scene(i) for i in range(128)]
    with tempfile.TemporaryDirectory() as tmp:
        bundle = make_random_bundle(Path(tmp) / "bundle", variant=args.variant, seed=0)
        t0 = time.perf_counter()
        bare_before = bare_forward(bundle, scenes, sizes, min_s=1.0 if args.quick else 4.0)
        cap = bare_before["64"]["targets_per_s"]
        rates = [0.5 * cap] if args.quick else [0.3 * cap, 0.7 * cap]
        results = {}
        for mode, batching in (("batching_on", True), ("batching_off", False)):
            print(f"served, {mode}:", flush=True)
            proc, port = start_server(bundle, args.threads, batching)
            try:
                results[mode] = asyncio.run(served(port, scenes, concurrency, rates, duration))
            finally:
                stop_server(proc)
            if batching:
                bare_between = bare_forward(bundle, scenes, sizes, min_s=1.0 if args.quick else 4.0)
        # the CPU may be shared: measure the bare forward again after the load runs and keep, per batch size, the
        # fastest of the three passes (the strictest reference for served_vs_bare)
        bare_after = bare_forward(bundle, scenes, sizes, min_s=1.0 if args.quick else 4.0)
        # the float64 network the server ran before the float32 path, right after the float32 pass
        bare_f64 = bare_forward(bundle, scenes, [1, 64], min_s=1.0 if args.quick else 4.0, precision="float64")
        triton = triton_f64 = None
        if args.triton and (TRITON_VENV / "bin" / "python").exists():
            print("served vs Triton (interleaved per client count):", flush=True)
            side = {"configs": tuple(args.configs or DEFAULT_CONFIGS),
                    "triton_batches": tuple(args.triton_batches or ((64,) if args.quick else (64, 16))),
                    "repeats": args.repeats or (1 if args.quick else 3),
                    "triton_pins": tuple(args.triton_pins or (("off",) if args.quick else ("off", "auto")))}
            triton_clients = [1, 8] if args.quick else [1, 8, 64]
            triton_s = args.triton_duration_s or (2.0 if args.quick else 15.0)
            triton = vs_triton(bundle, scenes, args.threads, triton_clients, triton_s, Path(tmp), **side)
            if args.float64_network:  # Triton with the float64 network cuae served before the float32 path
                print("served vs Triton with the float64 network:", flush=True)
                triton_f64 = vs_triton(bundle, scenes, args.threads, triton_clients, triton_s, Path(tmp), "float64",
                                       **side)
    passes = (bare_before, bare_between, bare_after)
    bare = {b: min((p[b] for p in passes), key=lambda r: r["ms_per_batch"]) for b in bare_before}
    # the CPU is shared: the bare passes right before and right after the batching-on server saw the same load
    adjacent64 = float(np.mean([bare_before["64"]["targets_per_s"], bare_between["64"]["targets_per_s"]]))
    adjacent1_ms = float(np.mean([bare_before["1"]["ms_per_batch"], bare_between["1"]["ms_per_batch"]]))
    cap = bare["64"]["targets_per_s"]
    on64 = results["batching_on"]["closed_loop"]["64"]["targets_per_s"]
    off64 = results["batching_off"]["closed_loop"]["64"]["targets_per_s"]
    single_p50 = results["batching_on"]["closed_loop"]["1"]["p50_ms"]
    bare_single = bare["1"]["ms_per_batch"]
    summary = {
        "served_vs_bare_at_64": on64 / cap,
        "served_vs_adjacent_bare_at_64": on64 / adjacent64,
        "batching_gain_at_64": on64 / off64,
        "single_p50_ms": single_p50,
        "bare_single_ms": bare_single,
        "single_p50_bound_ms": 1.2 * bare_single + 1.0,
        "adjacent_bare_single_ms": adjacent1_ms,
        "single_server_compute_ms_p50": results["batching_on"]["closed_loop"]["1"]["compute_ms_p50"],
        "single_overhead_ms_p50": results["batching_on"]["closed_loop"]["1"]["overhead_ms_p50"],
        "p50_ms_at_64": results["batching_on"]["closed_loop"]["64"]["p50_ms"],
        "p99_ms_at_64": results["batching_on"]["closed_loop"]["64"]["p99_ms"],
        "precision": "float32 (Settings.precision auto on CPU)",
        "served_compute": "process (Settings.compute default; batching on and off)",
        "bare_float64": bare_f64,
        # per-target compute of the served float32 network against float64, passes adjacent in time
        "float32_speedup_at_64": bare_after["64"]["targets_per_s"] / bare_f64["64"]["targets_per_s"],
        "float32_speedup_at_1": bare_f64["1"]["ms_per_batch"] / bare_after["1"]["ms_per_batch"],
        "vs_triton": triton,
        "vs_triton_float64_network": triton_f64,
        "targets": {"served_vs_bare_at_64": ">= 0.85", "batching_gain_at_64": ">= 1.0 (CPU), >= 5 (GPU)",
                    "single_p50_ms": "<= 1.2 * bare_single_ms + 1"},
    }
    summary["met"] = {"served_vs_bare_at_64": summary["served_vs_bare_at_64"] >= 0.85,
                      "batching_gain_at_64": summary["batching_gain_at_64"] >= 1.0,
                      "single_p50": single_p50 <= summary["single_p50_bound_ms"]}
    write_result(args.name, {
        **summary, "variant": args.variant, "quick": args.quick, "threads": args.threads,
        "duration_s_per_setting": duration, "device": "cpu", "cpu_count": os.cpu_count(),
        "load_average_1m": os.getloadavg()[0], "bare": bare,
        "bare_passes": {"before": bare_before, "between": bare_between, "after": bare_after}, "served": results,
        "wall_s": time.perf_counter() - t0, "environment": environment(),
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
