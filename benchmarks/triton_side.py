"""The NVIDIA Triton side of benchmarks.serve_load: PyTriton serving the project's own conversion and model.

Runs under the PyTriton venv (`bash benchmarks/triton_setup.sh`; PYTHONPATH = the repository and proto/):
  serve: `triton_side.py serve --bundle DIR [--threads 1] [--pin-cpus off]`: Triton (dynamic batching, max batch
         64, no queue delay) with one bound function: serialized PredictTrajectoriesRequest bytes in,
         PredictTrajectoriesResponse bytes out, through the same service.convert validation,
         model.trajectory.serving features, service.batching stacking and TrajectoryPredictor forward as `cuae serve`.
         `--pin-cpus auto` splits the CPUs as `cuae serve` does (pin_like_cuae). Prints {"event": "ready",
         "grpc_port": ...}, serves until SIGTERM.
  load:  `triton_side.py load --port P --clients C --duration-s D --requests FILE`: a closed loop of C clients
         (tritonclient.grpc.aio) over the requests in FILE (length-prefixed serialized requests); prints one JSON
         line with targets/s and p50/p90/p99, like serve_load's own closed loop.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np

MODEL = "cuae_trajectory"


def read_requests(path: Path) -> list[bytes]:
    data, out, i = path.read_bytes(), [], 0
    while i < len(data):
        (n,) = struct.unpack_from("<I", data, i)
        out.append(data[i + 4: i + 4 + n])
        i += 4 + n
    return out


def write_requests(path: Path, requests: list[bytes]) -> None:
    path.write_bytes(b"".join(struct.pack("<I", len(r)) + r for r in requests))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_infer(bundle: Path, precision: str = "auto"):
    """The bound function: a batch of request bytes -> response bytes, via the project's own code."""
    from cuae_proto.v1 import predictor_pb2 as pb

    from model.bundle import load_predictor
    from model.trajectory.serving import scene_modes
    from service import convert
    from service.batching import choose_bucket
    from service.predictor import Predictor, trajectory_precision
    from service.requests import Timing, TrajectoryResponse
    from service.settings import Settings

    settings = Settings(precision=precision)
    model = load_predictor(bundle, device="cpu", domain="trajectory", precision=trajectory_precision(settings, "cpu"))
    predictor = Predictor(settings, model)  # buckets, feature building; its batcher is not used
    cfg = model.sample_config

    def infer_one_batch(blobs: list[bytes]) -> list[bytes]:
        started = time.monotonic()
        reqs = [convert.trajectory_request_from_proto(pb.PredictTrajectoriesRequest.FromString(b), cfg, {}, settings)
                for b in blobs]
        arrays = [predictor.build_arrays(r) for r in reqs]
        bucket = max(choose_bucket(a, predictor.buckets) for a in arrays)
        t = time.monotonic()
        parts = predictor._run_trajectory_group(f"predict:{bucket.name}", arrays, record=False)  # cuae's forward
        compute_s = time.monotonic() - t
        sizes = [len(r.target_ids) for r in reqs]
        out = []
        info = model.info
        for req, arr, p in zip(reqs, arrays, parts, strict=True):
            agents = scene_modes(arr, p, req.target_ids, with_metrics=False)
            method = f"{info.get('latent_method', '')}:{p['method'] or info.get('inference', '')}"
            timing = Timing(0, int(compute_s * 1e6), int((time.monotonic() - started) * 1e6), sum(sizes), bucket.name)
            resp = TrajectoryResponse(req.header, req.scene_id, agents, method, predictor._model_version(info), timing,
                                      cfg.dt_s)
            out.append(convert.trajectory_response_to_proto(resp).SerializeToString())
        return out

    return infer_one_batch


def pin_like_cuae(threads: int) -> dict | None:
    """The CPU split `cuae serve --pin-cpus auto` makes, applied to PyTriton: this process (the bound function:
    conversion and forward, in series) on the last `threads` CPUs, tritonserver and its stub (gRPC, batching) on
    the rest. Triton's own host policies place model instances the same way."""
    import os

    from service.cpu_pinning import (
        available_cpus,
        cpu_quota,
        descendant_pids,
        pin_process,
        pin_this_process,
        plan_split,
    )

    split = plan_split("auto", "process", threads, available_cpus(), cpu_quota())
    if split is None:
        return None
    for pid in descendant_pids(os.getpid()):
        pin_process(pid, split.serving_cpus)
    pin_this_process(split.compute_cpus)
    return {"model_cpus": list(split.compute_cpus), "server_cpus": list(split.serving_cpus)}


def serve(args) -> int:
    import torch
    from pytriton.decorators import batch
    from pytriton.model_config import DynamicBatcher, ModelConfig, Tensor
    from pytriton.triton import Triton, TritonConfig

    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    run_batch = make_infer(Path(args.bundle), args.precision)

    @batch
    def infer(request: np.ndarray):
        blobs = [bytes(r[0]) for r in request]
        return {"response": np.array([[r] for r in run_batch(blobs)], dtype=object)}

    grpc_port, http_port, metrics_port = free_port(), free_port(), free_port()
    config = TritonConfig(grpc_address="127.0.0.1", grpc_port=grpc_port, http_address="127.0.0.1", http_port=http_port,
                          metrics_port=metrics_port, log_verbose=0)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    with Triton(config=config) as triton:
        triton.bind(model_name=MODEL, infer_func=infer,
                    inputs=[Tensor(name="request", dtype=bytes, shape=(1,))],
                    outputs=[Tensor(name="response", dtype=bytes, shape=(1,))],
                    config=ModelConfig(max_batch_size=args.max_batch_size,
                                       batcher=DynamicBatcher(max_queue_delay_microseconds=0)),
                    strict=False)
        triton.run()
        pinned = pin_like_cuae(args.threads) if args.pin_cpus == "auto" else None
        sys.stdout.write(json.dumps({"event": "ready", "grpc_port": grpc_port, "cpu_split": pinned}) + "\n")
        sys.stdout.flush()
        while not stop["now"]:
            time.sleep(0.1)
    return 0


async def closed_loop(port: int, requests: list[bytes], clients: int, duration_s: float) -> dict:
    import tritonclient.grpc.aio as tc

    lat: list[float] = []
    inputs = []
    for r in requests:
        inp = tc.InferInput("request", [1, 1], "BYTES")
        inp.set_data_from_numpy(np.array([[r]], dtype=object))
        inputs.append(inp)
    outputs = [tc.InferRequestedOutput("response")]
    client = tc.InferenceServerClient(f"127.0.0.1:{port}")
    first = None
    try:
        for inp in inputs[:4]:
            res = await client.infer(MODEL, [inp], outputs=outputs, client_timeout=300)
            first = first or bytes(res.as_numpy("response")[0][0])
        stop_at = time.perf_counter() + duration_s

        async def worker(k: int) -> None:
            i = k
            while time.perf_counter() < stop_at:
                t = time.perf_counter()
                await client.infer(MODEL, [inputs[i % len(inputs)]], outputs=outputs, client_timeout=300)
                lat.append(time.perf_counter() - t)
                i += clients

        start = time.perf_counter()
        await asyncio.gather(*(worker(k) for k in range(clients)))
        elapsed = time.perf_counter() - start
    finally:
        await client.close()
    a = np.asarray(lat) * 1e3
    return {"clients": clients, "requests": len(lat), "targets_per_s": len(lat) / elapsed,
            "p50_ms": float(np.percentile(a, 50)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)), "first_response_hex": first.hex() if first else ""}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    s = sub.add_parser("serve")
    s.add_argument("--bundle", required=True)
    s.add_argument("--threads", type=int, default=1)
    s.add_argument("--max-batch-size", type=int, default=64, help="Triton's dynamic batcher bound")
    s.add_argument("--precision", choices=("auto", "float32", "float64"), default="auto",
                   help="the trajectory network's precision (service.settings.Settings.precision)")
    s.add_argument("--pin-cpus", choices=("auto", "off"), default="off",
                   help="auto: the bound function's process and tritonserver on disjoint CPUs, as cuae serve does")
    lo = sub.add_parser("load")
    lo.add_argument("--port", type=int, required=True)
    lo.add_argument("--clients", type=int, required=True)
    lo.add_argument("--duration-s", type=float, required=True)
    lo.add_argument("--requests", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.mode == "serve":
        return serve(args)
    result = asyncio.run(closed_loop(args.port, read_requests(args.requests), args.clients, args.duration_s))
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
