"""Server settings: one typed, validated pydantic-settings object read from flags and `CUAE_*` environment variables.

Precedence: command-line flags (`cuae serve`) > environment (`CUAE_GRPC_PORT=50051`, lists as JSON:
`CUAE_MAPS='["maps/DR_USA_Roundabout_FT.osm"]'`) > the defaults below. The docker-compose file and the README list
the same names; tests/unit/deploy/test_compose.py checks that compose only uses names defined here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything `cuae serve` can be configured with."""

    model_config = SettingsConfigDict(env_prefix="CUAE_", extra="forbid")

    # what to serve
    trajectory_bundle: Path | None = None  # bundle directory (model.trajectory.bundle)
    image_bundle: Path | None = None  # bundle directory (model.image.bundle)
    maps: list[Path] = Field(default_factory=list)  # lanelet2 .osm files loaded at start; map id = file stem
    demo_scenes: Path | None = None  # JSON list of sample scenes for the REST page (written by `cuae demo`)
    device: Literal["cpu", "cuda", "auto"] = "cpu"  # explicit: "cuda" fails without a GPU, never a silent fallback
    torch_threads: int = Field(default=0, ge=0)  # 0 = leave torch's default
    # trajectory network precision: "auto" = float32 on CPU (batch-invariant row-padded products, ~2x faster than
    # float64 at batch 64), float64 on CUDA (cuBLAS float32 batch invariance is not verified); see
    # model.trajectory.predictor
    precision: Literal["auto", "float32", "float64"] = "auto"
    # where the forwards run: "process" = a spawned child that loads the same bundles, so the forward's Python does
    # not share the GIL with gRPC and conversion (service.compute_process; benchmarks.serve_load measures both);
    # "thread" = one compute thread of this process (one process, one copy of the weights)
    compute: Literal["thread", "process"] = "process"
    # with compute "process" and torch_threads >= 1: "auto" = the child runs on the last torch_threads CPUs of this
    # process's affinity mask and the serving parent on the rest, when at least one is left for the parent and no
    # cgroup CPU quota says the mask is shared (service.cpu_pinning; +17 % targets/s at 64 clients in one serve_load
    # run on 2 cores, +0 % in another); "off" = the scheduler places both
    pin_cpus: Literal["auto", "off"] = "auto"

    # transports
    host: str = "127.0.0.1"
    grpc_port: int = Field(default=50051, ge=0, le=65535)  # 0 = pick a free port
    metrics_port: int = Field(default=9464, ge=0, le=65535)  # Prometheus /metrics over HTTP (gRPC process)
    rest_port: int = Field(default=8080, ge=0, le=65535)
    enable_grpc: bool = True
    enable_rest: bool = False
    max_message_bytes: int = Field(default=4 * 1024 * 1024, ge=1024)  # parsing holds the GIL: 15 MB stalled 180 ms
    keepalive_time_ms: int = Field(default=60_000, ge=1000)  # server pings idle clients this often
    keepalive_timeout_ms: int = Field(default=20_000, ge=100)
    min_client_ping_interval_ms: int = Field(default=10_000, ge=0)  # clients may ping this often without GOAWAY
    tls_cert: Path | None = None  # PEM server certificate chain (TLS when set with tls_key)
    tls_key: Path | None = None
    tls_client_ca: Path | None = None  # PEM CA: when set, clients must present a certificate it signed (mTLS)
    drain_delay_s: float = Field(default=2.0, ge=0)  # SIGTERM: NOT_SERVING but serving on this long (LBs move away)
    grace_s: float = Field(default=10.0, ge=0)  # then: new RPCs refused, in-flight work drained for up to this long
    # False: listen at once, health NOT_SERVING while warming up (Kubernetes probes, compose healthchecks). True: the
    # port refuses connections until warmed up, so a balancer without active health checks (open-source nginx) fails
    # over on the refused connect instead of passing on the warming replica's UNAVAILABLE (issue 14)
    listen_after_warm_up: bool = False
    max_body_bytes: int = Field(default=4 * 1024 * 1024, ge=1024)  # REST request bodies (413 beyond)

    # admission (before any parsing) and the threads that parse and convert off the event loop
    max_inflight_requests: int = Field(default=128, ge=1)  # per process, both transports; beyond: RESOURCE_EXHAUSTED
    conversion_threads: int = Field(default=2, ge=1)

    # batching
    batching: bool = True  # False: every request runs alone (the benchmark's baseline)
    max_batch_size: int = Field(default=64, ge=1)  # targets per forward
    max_wait_ms: float = Field(default=0.0, ge=0)  # extra wait for company after the first request (0: what is queued)
    max_queue_size: int = Field(default=1024, ge=1)  # queued targets; beyond it RESOURCE_EXHAUSTED
    neighbour_buckets: list[int] = Field(default_factory=lambda: [16, 64])  # padded neighbour counts
    polyline_buckets: list[int] = Field(default_factory=lambda: [32, 128])  # padded map-segment counts

    # input limits (INVALID_ARGUMENT beyond them)
    max_agents: int = Field(default=256, ge=1)
    max_targets: int = Field(default=64, ge=1)
    max_states_per_agent: int = Field(default=100, ge=1)
    max_polylines: int = Field(default=2048, ge=0)
    max_points_per_polyline: int = Field(default=2000, ge=2)
    max_samples: int = Field(default=16, ge=1)  # images per request
    max_image_bytes: int = Field(default=2 * 1024 * 1024, ge=1024)  # below max_message_bytes, so it is reached
    max_image_pixels: int = Field(default=1024 * 1024, ge=64 * 64)  # width x height, checked before decoding
    inline_map_cache_bytes: int = Field(default=64 * 1024 * 1024, ge=0)  # validated inline maps kept (LRU)

    @field_validator("neighbour_buckets", "polyline_buckets")
    @classmethod
    def _sorted_positive(cls, value: list[int]) -> list[int]:
        if not value or any(v <= 0 for v in value):
            raise ValueError("buckets must be a non-empty list of positive sizes")
        return sorted(set(value))

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key must be given together")
        if self.tls_client_ca is not None and self.tls_cert is None:
            raise ValueError("tls_client_ca (mutual TLS) needs tls_cert and tls_key")
        if not (self.enable_grpc or self.enable_rest):
            raise ValueError("enable at least one of enable_grpc and enable_rest")
        return self
