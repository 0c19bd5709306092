"""`cuae serve`: run the gRPC server (with a Prometheus /metrics port), the REST demo, or both in one process.

Flags override `CUAE_*` environment variables (service.settings). When the servers listen and every bucket is warmed
up, one JSON line `{"event": "ready", "grpc_port": ..., "metrics_port": ..., "rest_port": ...}` goes to stdout
(port 0 picks free ports; orchestration such as `cuae demo` reads that line). SIGTERM or SIGINT: NOT_SERVING,
serve on for --drain-delay-s, then refuse new requests, finish in-flight ones for up to --grace-s, stop, exit 0.
The serving itself is service.server.serve.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path
from typing import Any

from cuae_cli.common import UsageError

# flag -> settings field (None defaults: only given flags override the environment)
_FLAGS: list[tuple[str, str, dict[str, Any]]] = [
    ("--trajectory-bundle", "trajectory_bundle", {"type": Path, "help": "trajectory bundle directory"}),
    ("--image-bundle", "image_bundle", {"type": Path, "help": "image bundle directory"}),
    ("--map", "maps", {"type": Path, "action": "append", "help": "lanelet2 .osm map to load (repeatable; id = stem)"}),
    ("--demo-scenes", "demo_scenes", {"type": Path, "help": "JSON sample scenes for the REST page"}),
    ("--device", "device", {"choices": ["cpu", "cuda", "auto"], "help": "compute device (no silent fallback)"}),
    ("--torch-threads", "torch_threads", {"type": int}),
    ("--precision", "precision", {"choices": ["auto", "float32", "float64"],
                                  "help": "trajectory network: auto = float32 on CPU, float64 on CUDA"}),
    ("--compute", "compute", {"choices": ["thread", "process"],
                              "help": "forwards on a thread of this process or in a child process (own GIL)"}),
    ("--pin-cpus", "pin_cpus", {"choices": ["auto", "off"],
                                "help": "auto (default): compute child and serving parent on disjoint CPUs"}),
    ("--host", "host", {}),
    ("--grpc-port", "grpc_port", {"type": int, "help": "0 = a free port"}),
    ("--metrics-port", "metrics_port", {"type": int, "help": "Prometheus port of the gRPC process (0 = free)"}),
    ("--rest-port", "rest_port", {"type": int}),
    ("--max-batch-size", "max_batch_size", {"type": int}),
    ("--max-wait-ms", "max_wait_ms", {"type": float}),
    ("--max-queue-size", "max_queue_size", {"type": int}),
    ("--max-message-bytes", "max_message_bytes", {"type": int}),
    ("--drain-delay-s", "drain_delay_s", {"type": float,
                                          "help": "SIGTERM: report NOT_SERVING but serve on this long"}),
    ("--grace-s", "grace_s", {"type": float, "help": "then finish in-flight requests for up to this long"}),
    ("--max-inflight-requests", "max_inflight_requests", {"type": int,
                                                          "help": "beyond it RESOURCE_EXHAUSTED / 429 at once"}),
    ("--max-body-bytes", "max_body_bytes", {"type": int, "help": "REST bodies beyond it: 413"}),
    ("--tls-cert", "tls_cert", {"type": Path}),
    ("--tls-key", "tls_key", {"type": Path}),
    ("--tls-client-ca", "tls_client_ca", {"type": Path, "help": "require client certificates (mutual TLS)"}),
]


def configure(parser: argparse.ArgumentParser) -> None:
    for flag, dest, kwargs in _FLAGS:
        parser.add_argument(flag, dest=dest, default=None, **kwargs)
    parser.add_argument("--rest", dest="enable_rest", action="store_const", const=True, default=None,
                        help="also serve the REST demo (in the same process, sharing the batcher)")
    parser.add_argument("--no-grpc", dest="enable_grpc", action="store_const", const=False, default=None,
                        help="REST demo only")
    parser.add_argument("--no-batching", dest="batching", action="store_const", const=False, default=None,
                        help="every request runs alone (baseline)")
    parser.add_argument("--listen-after-warm-up", dest="listen_after_warm_up", action="store_const", const=True,
                        default=None, help="refuse connections until warmed up (balancers without health checks)")
    parser.add_argument("--log-level", default="INFO")


def settings_from_args(args: argparse.Namespace):
    from pydantic import ValidationError

    from service.settings import Settings

    names = [dest for _, dest, _ in _FLAGS] + ["enable_rest", "enable_grpc", "batching", "listen_after_warm_up"]
    overrides = {k: getattr(args, k) for k in names if getattr(args, k, None) is not None}
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "settings"
        raise UsageError(f"--{where.replace('_', '-')} (or CUAE_{where.upper()}): {first['msg']}") from exc


def _ready_line(**ports: int) -> None:
    sys.stdout.write(json.dumps({"event": "ready", **ports}) + "\n")
    sys.stdout.flush()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings = settings_from_args(args)
    import torch

    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    from service.server import serve

    return asyncio.run(serve(settings, _ready_line))
