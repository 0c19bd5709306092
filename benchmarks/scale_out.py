"""Replicas behind nginx on loopback: throughput of 1 vs 2 replicas, kill -9 under load, a rolling restart.

`python -m benchmarks.scale_out [--quick] [--replicas 3] [--variant tiny]`

Starts N `python -m cuae_cli serve` replicas (one torch thread each, fixed ports) and Debian's nginx rendered from
deploy/nginx/nginx.conf.template, then drives them with the project's async client (clients.grpc_client,
retries on UNAVAILABLE on) in a closed loop of C concurrent callers. Every response names the replica that
answered (nginx's `x-cuae-upstream` header) and its bundle hash.
 1. `scale`: targets/s through a balancer with one replica, then with two (`scale.two_over_one`);
 2. `rolling`: under load, SIGTERM one replica, wait for its exit, restart it on its port, wait for SERVING, next;
    `rolling.failed` = calls that failed as the client sees them (with its retries);
 3. `kill`: under load, `kill -9` one replica: `kill.failed`, `kill.recovery_s` (from the kill to the end of the
    last call that failed or took over 3x the p99 before the kill) and `kill.from_dead_after_kill` (responses
    that came from the dead replica after the kill; must be 0).
Before the load, the same request goes to every replica directly: `consistency` checks that all serve the same
bundle hash and the same response bytes (server timing cleared). The load average goes into the result: with other
jobs on the two cores, two_over_one falls below 2.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import environment, write_result
from benchmarks.replicas import Balancer, Replica

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "proto"))


@dataclass
class Call:
    start_s: float
    end_s: float
    ok: bool
    code: str  # "OK" or the grpc status name
    upstream: str  # the replica that answered last ("" on failure)
    bundle_hash: str
    details: str = ""  # the error message on failure


def scenes_for_load(n: int) -> list:
    from benchmarks.serve_load import make_scene

    return [make_scene(i) for i in range(n)]


async def predict_via(client, request, timeout_s: float):
    """One Predict through the client's retry loop, returning (response, the replica nginx says answered)."""

    async def method(req, timeout):
        call = client.trajectory.Predict(req, timeout=timeout)
        metadata = await call.initial_metadata()
        response = await call
        upstream = dict(metadata or ()).get("x-cuae-upstream", "")
        return response, upstream.split(",")[-1].strip()

    return await client._call(method, request, timeout_s)


async def closed_loop(target: str, requests: list, clients: int, duration_s: float, t0: float,
                      stop: asyncio.Event | None = None, timeout_s: float = 5.0) -> list[Call]:
    """C callers, each sending its next request when the last returned, for duration_s (or until `stop`)."""
    import grpc

    from clients.grpc_client import AsyncCuaeClient, ClientConfig

    calls: list[Call] = []
    stop_at = time.perf_counter() + duration_s
    async with AsyncCuaeClient(ClientConfig(target=target, timeout_s=timeout_s)) as client:
        await predict_via(client, requests[0], 30.0)  # connect and warm the path

        async def worker(k: int) -> None:
            i = k
            while time.perf_counter() < stop_at and not (stop is not None and stop.is_set()):
                t = time.perf_counter()
                try:
                    resp, upstream = await predict_via(client, requests[i % len(requests)], timeout_s)
                    calls.append(Call(t - t0, time.perf_counter() - t0, True, "OK", upstream,
                                      resp.model.bundle_hash))
                except grpc.aio.AioRpcError as exc:
                    calls.append(Call(t - t0, time.perf_counter() - t0, False, exc.code().name, "", "",
                                      exc.details() or ""))
                i += clients

        await asyncio.gather(*(worker(k) for k in range(clients)))
    return calls


def summarise(calls: list[Call], elapsed_s: float) -> dict:
    ok = [c for c in calls if c.ok]
    lat = np.asarray([c.end_s - c.start_s for c in ok]) * 1e3
    codes: dict[str, int] = {}
    for c in calls:
        if not c.ok:
            codes[c.code] = codes.get(c.code, 0) + 1
    by_upstream: dict[str, int] = {}
    for c in ok:
        by_upstream[c.upstream] = by_upstream.get(c.upstream, 0) + 1
    details = sorted({c.details for c in calls if not c.ok})[:3]
    return {"calls": len(calls), "ok": len(ok), "failed": len(calls) - len(ok), "failed_by_code": codes,
            "failure_details": details,
            "targets_per_s": len(ok) / elapsed_s if elapsed_s > 0 else 0.0,
            "p50_ms": float(np.percentile(lat, 50)) if len(lat) else None,
            "p99_ms": float(np.percentile(lat, 99)) if len(lat) else None,
            "by_upstream": by_upstream, "bundle_hashes": sorted({c.bundle_hash for c in ok})}


def consistency(replicas: list[Replica], scene) -> dict:
    """The same request to every replica directly: same bundle hash, same bytes (timing cleared)."""
    from cuae_proto.v1 import predictor_pb2 as pb

    from clients.grpc_client import CuaeClient

    hashes, payloads = [], []
    for r in replicas:
        with CuaeClient(r.target) as client:
            resp = client.predict(scene, timeout_s=30)
        hashes.append(resp.model.bundle_hash)
        resp.ClearField("timing")
        payloads.append(resp.SerializeToString(deterministic=True))
    assert isinstance(payloads[0], bytes) and pb.PredictTrajectoriesResponse.FromString(payloads[0]).agents
    return {"replicas": len(replicas), "bundle_hashes": sorted(set(hashes)), "same_hash": len(set(hashes)) == 1,
            "same_bytes": len(set(payloads)) == 1, "response_bytes": len(payloads[0])}


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat), 0 when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def throughput(target: str, requests: list, clients: int, duration_s: float,
               processes: dict[str, int] | None = None) -> dict:
    """Closed-loop targets/s through `target`; with `processes` (name -> pid), the CPU each used per wall second
    (the load generator is this process), which shows whether the replicas got their cores."""
    procs = {"client": os.getpid(), **(processes or {})}
    cpu0, t0 = {k: cpu_seconds(p) for k, p in procs.items()}, time.perf_counter()
    calls = asyncio.run(closed_loop(target, requests, clients, duration_s, t0))
    wall = time.perf_counter() - t0
    cores = {k: (cpu_seconds(p) - cpu0[k]) / wall for k, p in procs.items()}
    start = min(c.start_s for c in calls)
    return {**summarise(calls, max(c.end_s for c in calls) - start), "cpu_cores_used": cores}


def closed_loop_calls(target: str, requests: list, clients: int, duration_s: float) -> list[Call]:
    """The calls of one closed-loop run (blocking)."""
    return asyncio.run(closed_loop(target, requests, clients, duration_s, time.perf_counter()))


def start_all(replicas: list[Replica]) -> float:
    t = time.perf_counter()
    with ThreadPoolExecutor(len(replicas)) as pool:
        list(pool.map(lambda r: r.start(), replicas))
    return time.perf_counter() - t


def under_load(target: str, requests: list, clients: int, action, max_s: float) -> tuple[list[Call], dict, float]:
    """Run the closed loop while `action(t0)` (a blocking function, in a thread) runs; stop when it returns."""

    async def main():
        stop = asyncio.Event()
        t0 = time.perf_counter()
        load = asyncio.create_task(closed_loop(target, requests, clients, max_s, t0, stop))
        info = await asyncio.to_thread(action, t0)
        stop.set()
        return await load, info, t0

    calls, info, t0 = asyncio.run(main())
    return calls, info, time.perf_counter() - t0


def rolling_restart(replicas: list[Replica], target: str, requests: list, clients: int, settle_s: float) -> dict:
    """SIGTERM each of `replicas` in turn under load (the balancer may hold more), restart, wait for SERVING."""
    from clients.grpc_client import CuaeClient

    def action(t0: float) -> dict:
        time.sleep(settle_s)
        steps = []
        for r in replicas:
            t = time.perf_counter()
            drain_s = r.terminate(timeout_s=r.grace_s + 10)
            r.start()
            with CuaeClient(r.target) as client:
                client.wait_until_serving(timeout_s=120)  # after the ready line it is SERVING at once
            steps.append({"port": r.port, "sigterm_at_s": t - t0, "drain_s": drain_s,
                          "back_serving_after_s": time.perf_counter() - t})
        time.sleep(settle_s)
        return {"steps": steps}

    calls, info, elapsed = under_load(target, requests, clients, action, max_s=600)
    return {**summarise(calls, elapsed), **info, "wall_s": elapsed}


def kill_one(victim: Replica, target: str, requests: list, clients: int, before_s: float, after_s: float) -> dict:
    def action(t0: float) -> dict:
        time.sleep(before_s)
        kill_at = time.perf_counter() - t0
        victim.kill()
        time.sleep(after_s)
        return {"kill_at_s": kill_at}

    calls, info, elapsed = under_load(target, requests, clients, action, max_s=before_s + after_s + 60)
    return {**summarise(calls, elapsed), **kill_analysis(calls, info["kill_at_s"], victim.target, elapsed)}


def kill_analysis(calls: list[Call], kill_at: float, dead: str, elapsed_s: float) -> dict:
    """Recovery after a kill at `kill_at` s: the end of the last call that failed or took over 3x the p99 before it
    (0 when none did), responses from the dead replica among calls started after the kill, and the calls after."""
    before = [c for c in calls if c.end_s < kill_at and c.ok]
    p99_before = float(np.percentile([c.end_s - c.start_s for c in before], 99)) if before else 1.0
    disturbed = [c for c in calls if c.end_s >= kill_at and (not c.ok or c.end_s - c.start_s > 3 * p99_before)]
    recovery_s = max((c.end_s - kill_at for c in disturbed), default=0.0)
    from_dead = sum(1 for c in calls if c.ok and c.start_s > kill_at and c.upstream == dead)
    after = [c for c in calls if c.start_s > kill_at + recovery_s]
    return {"kill_at_s": kill_at, "dead_replica": dead, "p99_before_ms": p99_before * 1e3, "recovery_s": recovery_s,
            "disturbed_calls": len(disturbed), "from_dead_after_kill": from_dead,
            "after_recovery": summarise(after, max(elapsed_s - kill_at - recovery_s, 1e-9)) if after else None}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two replicas, short phases (under a minute)")
    parser.add_argument("--replicas", type=int, default=None, help="replicas for the kill and rolling phases (2-3)")
    parser.add_argument("--variant", default="tiny", help="model variant, random-init weights")
    parser.add_argument("--clients", type=int, default=None, help="concurrent callers")
    parser.add_argument("--duration-s", type=float, default=None, help="seconds per throughput setting")
    parser.add_argument("--name", default=None, help="results file name (default scale_out, scale_out_quick)")
    args = parser.parse_args(argv)
    from model.trajectory.bundle import make_random_bundle

    n = args.replicas or (2 if args.quick else 3)
    if n < 2:
        parser.error("--replicas: at least 2")
    clients = args.clients or (16 if args.quick else 32)
    duration = args.duration_s or (3.0 if args.quick else 20.0)
    name = args.name or ("scale_out_quick" if args.quick else "scale_out")
    from cuae_proto.v1 import predictor_pb2 as pb

    requests = [pb.PredictTrajectoriesRequest(scene=s) for s in scenes_for_load(64)]
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        bundle = make_random_bundle(Path(tmp) / "bundle", variant=args.variant, seed=0)
        # --quick warms up only the shape bucket its scenes use (n16_p128): a start costs less warm-up
        env = {"CUAE_NEIGHBOUR_BUCKETS": "[16]", "CUAE_POLYLINE_BUCKETS": "[128]"} if args.quick else {}
        # nginx (open source) has no active health checks and cannot fail over on a status inside the trailers: a
        # replica keeps its port refusing connections until warm, so nginx moves on at the connect (issue 14)
        replicas = [Replica(bundle, threads=1, grace_s=5.0, env=env, extra=["--listen-after-warm-up"])
                    for _ in range(n)]
        try:
            startup_s = start_all(replicas)
            print(f"{n} replicas SERVING after {startup_s:.1f} s", flush=True)
            same = consistency(replicas, requests[0].scene)
            print(f"consistency: {same}", flush=True)
            with Balancer([replicas[0].port], Path(tmp) / "lb1") as lb1:
                one = throughput(lb1.target, requests, clients, duration,
                                 {"nginx": lb1.worker_pid(), "replica_0": replicas[0].proc.pid})
            with Balancer([r.port for r in replicas[:2]], Path(tmp) / "lb2") as lb2:
                two = throughput(lb2.target, requests, clients, duration,
                                 {"nginx": lb2.worker_pid(), "replica_0": replicas[0].proc.pid,
                                  "replica_1": replicas[1].proc.pid})
            ratio = two["targets_per_s"] / one["targets_per_s"]
            print(f"scale: 1 replica {one['targets_per_s']:.1f}/s, 2 replicas {two['targets_per_s']:.1f}/s, "
                  f"x{ratio:.2f}; cores used {one['cpu_cores_used']} / {two['cpu_cores_used']}", flush=True)
            with Balancer([r.port for r in replicas], Path(tmp) / "lbn") as lb:
                # --quick restarts one replica (a restart costs ~15 s of warm-up on this CPU), the full run all
                restarted = replicas[:1] if args.quick else replicas
                rolling = rolling_restart(restarted, lb.target, requests, clients, settle_s=1.0 if args.quick else 3.0)
                print(f"rolling: {rolling['failed']} failed of {rolling['calls']} ({rolling['failed_by_code']})",
                      flush=True)
                killed = kill_one(replicas[0], lb.target, requests, clients, before_s=2.0 if args.quick else 5.0,
                                  after_s=3.0 if args.quick else 10.0)
                print(f"kill -9: {killed['failed']} failed of {killed['calls']}, recovery {killed['recovery_s']:.2f} s,"
                      f" from the dead replica after the kill: {killed['from_dead_after_kill']}", flush=True)
                nginx_errors = [ln for ln in lb.error_log().splitlines() if "[error]" in ln][:5]
        finally:
            for r in replicas:
                r.close()
    load_after = os.getloadavg()
    hashes = sorted(set(one["bundle_hashes"]) | set(two["bundle_hashes"]) | set(rolling["bundle_hashes"])
                    | set(killed["bundle_hashes"]) | set(same["bundle_hashes"]))
    write_result(name, {
        "scale": {"two_over_one": ratio, "one": one, "two": two, "clients": clients, "duration_s": duration},
        "kill": {**killed, "failed": killed["failed"]},
        "rolling": {**rolling, "restarted": len(restarted)},
        "consistency": {**same, "hashes_seen_under_load": hashes},
        "replicas": n, "variant": args.variant, "quick": args.quick, "torch_threads_per_replica": 1,
        "startup_s": startup_s, "balancer": "nginx " + _nginx_version(), "nginx_error_sample": nginx_errors,
        "load_average_before": list(load_before), "load_average_after": list(load_after),
        "cpu_count": os.cpu_count(), "wall_s": time.perf_counter() - t_start, "environment": environment(),
    })
    return 0


def _nginx_version() -> str:
    import subprocess

    from benchmarks.replicas import nginx_binary

    out = subprocess.run([nginx_binary() or "nginx", "-v"], capture_output=True, text=True, timeout=10)
    return out.stderr.strip().split("/")[-1]


if __name__ == "__main__":
    sys.exit(main())
