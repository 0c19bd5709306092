"""Prometheus metrics of the service, declared once at module level (adapters only call `.labels(...)`).

Names follow Prometheus conventions (`_seconds`, `_total`) and mirror Triton's counts so that the average batch size
is `cuae_inference_count_total / cuae_execution_count_total`.
"""

from __future__ import annotations

from prometheus_client import Counter, Gauge, Histogram, Info

_LATENCY_BUCKETS_S = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)

REQUEST_LATENCY_SECONDS = Histogram(
    "cuae_request_duration_seconds", "Request latency from receipt to response", ["transport", "method", "code"],
    buckets=_LATENCY_BUCKETS_S,
)
REQUESTS_TOTAL = Counter("cuae_requests_total", "Requests by outcome", ["transport", "method", "code"])
QUEUE_SECONDS = Histogram(
    "cuae_queue_duration_seconds", "Time from enqueue to the start of the forward", ["model"],
    buckets=_LATENCY_BUCKETS_S,
)
COMPUTE_SECONDS = Histogram(
    "cuae_compute_duration_seconds", "Batched forward time", ["model", "bucket"], buckets=_LATENCY_BUCKETS_S
)
BATCH_SIZE = Histogram(
    "cuae_batch_size", "Targets (or images) per forward", ["model"], buckets=(1, 2, 4, 8, 16, 32, 64, 128, 256)
)
PADDING_FRACTION = Histogram(
    "cuae_padding_fraction", "Share of padded slots in a forward's shape bucket", ["model", "kind"],
    buckets=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
)
QUEUE_DEPTH = Gauge("cuae_queue_depth", "Queued targets (or images) waiting for a forward", ["model"])
INFLIGHT = Gauge("cuae_inflight_requests", "Requests being handled", ["transport"])
# expired | cancelled | deadline_unmeetable
DROPPED_TOTAL = Counter("cuae_dropped_total", "Work dropped before compute", ["model", "reason"])
# queue_full | inflight_full
REJECTED_TOTAL = Counter("cuae_rejected_total", "Requests rejected at admission", ["model", "reason"])
UNDELIVERED_TOTAL = Counter(
    "cuae_undelivered_answers_total", "Answers computed but not sent: the call ended before the send", ["transport"]
)
INFERENCE_COUNT = Counter("cuae_inference_count_total", "Targets (or images) computed", ["model"])
EXECUTION_COUNT = Counter("cuae_execution_count_total", "Forwards executed", ["model"])
MODEL_INFO = Info("cuae_model", "Loaded bundle per domain: name, version, bundle_hash, device", ["domain"])
LOOP_LAG_SECONDS = Histogram(
    "cuae_event_loop_lag_seconds", "How much later than asked the serving event loop woke a 10 ms timer",
    buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.25, 0.5, 1.0, 2.5),
)
LOOP_LAG_MAX_SECONDS = Gauge("cuae_event_loop_lag_max_seconds", "The longest event-loop lag since start")
