"""The REST demo: FastAPI routes mirroring the gRPC contract, health/readiness, /metrics and the web page.

Every route is a thin adapter: an admission slot (the process's in-flight bound, shared with gRPC) -> the body,
read up to `max_body_bytes` (413 beyond, before parsing) -> off the event loop (Predictor.offload): JSON, the counts
checked against the limits before full validation (schemas.check_counts), the strict pydantic body (schemas.py), the
proto message (json_format), service.convert -> the shared Predictor (the same in-process batcher gRPC uses) ->
proto -> JSON, off the loop again. Errors map through service.errors; echoed values are cut (issue 11).
When the settings enable gRPC too, the gRPC server lives inside this app's lifespan (one process, one batcher).
"""

from __future__ import annotations

import json
import logging
import math
import time
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import numpy as np
from cuae_proto.v1 import predictor_pb2 as pb
from fastapi import FastAPI, Header, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import BaseModel, ValidationError

from model.trajectory.serving import MAP_TYPES
from service import convert, metrics
from service.errors import SHOWN_CHARS, InvalidRequest, PayloadTooLarge, ServiceError, http_status, shown
from service.page import PAGE_HTML
from service.predictor import Predictor
from service.schemas import (
    PredictImagesIn,
    PredictTrajectoriesIn,
    ReconstructImagesIn,
    ReconstructTrajectoriesIn,
    body_dict,
    check_counts,
)

log = logging.getLogger(__name__)
DRAW_RADIUS_M = 60.0  # map polylines returned with a demo scene: within this distance of an agent
MAX_ERRORS_SHOWN = 10  # validation errors listed in a 422 body


async def read_body(request: Request, limit_bytes: int) -> bytes:
    """The request body, refusing (PayloadTooLarge, 413) beyond `limit_bytes` before reading or while streaming."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit_bytes:
        raise PayloadTooLarge(f"body of {int(declared)} bytes exceeds the limit of {limit_bytes} bytes")
    chunks, total = [], 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit_bytes:
            raise PayloadTooLarge(f"body exceeds the limit of {limit_bytes} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def parse_body(data: bytes, schema: type[BaseModel], message_type: type, limits) -> Any:
    """Body bytes -> the proto message: JSON, counts before full validation, the strict schema, json_format."""
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise InvalidRequest("body", f"not JSON ({type(exc).__name__}: {shown(str(exc))})") from exc
    check_counts(doc, limits)
    try:
        body = schema.model_validate(doc)
    except ValidationError as exc:
        raise RequestValidationError([{**e, "loc": ("body", *e.get("loc", ()))} for e in exc.errors()]) from exc
    return convert.proto_from_json(body_dict(body), message_type)


def timeout_ms(value: str | None) -> float | None:
    """The optional `x-timeout-ms` header: a finite number of milliseconds > 0, else InvalidRequest."""
    if value is None:
        return None
    try:
        ms = float(value)
    except ValueError:
        raise InvalidRequest("x-timeout-ms", f"{shown(value)} is not a number of milliseconds") from None
    if not math.isfinite(ms) or ms <= 0:
        raise InvalidRequest("x-timeout-ms", f"must be a finite number of milliseconds > 0, got {shown(value)}")
    return ms


def load_demo_scenes(path: Path | None) -> list[dict[str, Any]]:
    """A JSON list of {"title", "request": PredictTrajectoriesRequest JSON}; validated as protos at start."""
    if path is None:
        return []
    try:
        items = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read demo scenes ({exc})") from exc
    for i, item in enumerate(items):
        try:
            msg = convert.proto_from_json(item["request"], pb.PredictTrajectoriesRequest)
        except (KeyError, TypeError, InvalidRequest) as exc:
            raise ValueError(f"{path}: scene {i} is not a PredictTrajectoriesRequest ({exc})") from exc
        item["request"] = convert.proto_to_json(msg)  # every field spelled out (proto3 JSON omits zeros)
    return items


def _polylines_to_draw(predictor: Predictor, request: dict[str, Any]) -> list[dict[str, Any]]:
    scene = request["scene"]
    ctx = scene.get("map") or {}
    if "inline_map" in ctx:
        return [{"type": p["type"], "points": [[q["x_m"], q["y_m"]] for q in p["points"]]}
                for p in ctx["inline_map"]["polylines"]]
    if "map_id" not in ctx or ctx["map_id"] not in predictor.maps:
        return []
    centres = np.array([[s["x_m"], s["y_m"]] for a in scene["agents"] for s in a["states"]])
    out = []
    polylines = predictor.maps[ctx["map_id"]]
    for line, typ in zip(polylines.polylines, polylines.types, strict=True):
        d = np.linalg.norm(line[:, None, :] - centres[None], axis=-1).min()
        if d <= DRAW_RADIUS_M:
            out.append({"type": MAP_TYPES[typ], "points": line.round(2).tolist()})
    return out


def create_app(predictor: Predictor, grpc_server: Any | None = None, demo_scenes: list[dict] | None = None) -> FastAPI:
    """The FastAPI app over `predictor`; starts (warms up) the predictor, and the gRPC server if given, unless
    already started (`cuae serve` warms up before uvicorn starts, so that a failed warm-up exits 2 with one line)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if grpc_server is not None:
            if not grpc_server.started:
                await grpc_server.start()  # warms the predictor up as well
        elif not predictor.ready:
            await predictor.start()
        yield
        if grpc_server is not None:
            await grpc_server.stop()
        else:
            await predictor.drain(predictor.settings.grace_s)
            await predictor.stop()

    app = FastAPI(title="cuae-serve", version="1", lifespan=lifespan,
                  description="REST mirror of the cuae_proto.v1 gRPC contract, plus a demo page.")
    _add_error_handlers(app)
    _add_request_metrics(app)
    _add_probe_routes(app, predictor)
    _add_model_routes(app, predictor)
    _add_demo_routes(app, predictor, list(demo_scenes or []))
    return app


def _add_error_handlers(app: FastAPI) -> None:
    """ServiceError -> its HTTP status with the field; a schema violation -> 422 without the offending input."""

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError):
        body: dict[str, Any] = {"detail": str(exc)}
        if isinstance(exc, InvalidRequest):
            body["field"] = exc.field
        return JSONResponse(body, status_code=http_status(exc))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError):
        # without the offending input: it may hold NaN, which JSON cannot carry
        errors = [{"loc": [x[:SHOWN_CHARS] if isinstance(x, str) else x for x in e.get("loc", ())],
                   "msg": str(e.get("msg", ""))[:200], "type": e.get("type", "")} for e in exc.errors()]
        field = ".".join(str(x) for x in errors[0]["loc"][1:]) if errors else "body"
        body: dict[str, Any] = {"detail": errors[:MAX_ERRORS_SHOWN], "field": field}
        if len(errors) > MAX_ERRORS_SHOWN:
            body["errors_not_shown"] = len(errors) - MAX_ERRORS_SHOWN
        return JSONResponse(body, status_code=422)


def _add_request_metrics(app: FastAPI) -> None:
    """Every HTTP request counted and timed per route and status code, in flight gauged (Prometheus)."""

    @app.middleware("http")
    async def _observe(request: Request, call_next):
        started = time.monotonic()
        metrics.INFLIGHT.labels("rest").inc()
        code = "500"
        try:
            response = await call_next(request)
            code = str(response.status_code)
            return response
        finally:
            metrics.INFLIGHT.labels("rest").dec()
            route = request.scope.get("route")
            name = getattr(route, "path", "unmatched")
            metrics.REQUESTS_TOTAL.labels("rest", name, code).inc()
            metrics.REQUEST_LATENCY_SECONDS.labels("rest", name, code).observe(time.monotonic() - started)


def _add_probe_routes(app: FastAPI, predictor: Predictor) -> None:
    """The demo page, liveness, readiness and the Prometheus scrape."""

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def page() -> str:
        return PAGE_HTML

    @app.get("/healthz")
    async def healthz() -> dict[str, str]:
        return {"status": "alive"}

    @app.get("/readyz")
    async def readyz():
        if predictor.ready:
            return {"status": "ready"}
        return JSONResponse({"status": "not ready"}, status_code=503)

    @app.get("/metrics", include_in_schema=False)
    async def prometheus() -> Response:
        return Response(generate_latest(), media_type=CONTENT_TYPE_LATEST)


def _body_schema(schema: type[BaseModel]) -> dict:
    """OpenAPI: the body is read by the route itself (limits first), so its schema is declared here."""
    return {"requestBody": {"required": True, "content": {"application/json": {
        "schema": schema.model_json_schema()}}}}


def _add_model_routes(app: FastAPI, predictor: Predictor) -> None:
    """The REST mirror of the four model RPCs and the two Info RPCs."""

    async def handle(domain: str, request: Request, header: str | None, schema: type[BaseModel], message_type,
                     to_request, run, to_proto) -> dict:
        """Admission, limits, parse + convert off the loop, predict, convert back off the loop."""
        received = time.monotonic()
        predictor.admission.enter(domain)
        try:
            ms = timeout_ms(header)
            deadline_s = None if ms is None else time.monotonic() + ms / 1000.0
            predictor.check_deadline(domain, deadline_s)
            data = await read_body(request, predictor.settings.max_body_bytes)
            req = await predictor.prepare_request(
                domain, deadline_s, lambda: to_request(parse_body(data, schema, message_type, predictor.settings)))
            resp = await run(req, received, deadline_s)
            return await predictor.offload_answer(lambda: convert.proto_to_json(to_proto(resp)))
        finally:
            predictor.admission.leave()

    @app.get("/v1/trajectory/info")
    async def trajectory_info() -> dict:
        return convert.proto_to_json(convert.model_info_to_proto(predictor.trajectory_info()))

    def traj_request(msg):
        return convert.trajectory_request_from_proto(msg, predictor.trajectory_sample_config(), predictor.maps,
                                                     predictor.settings)

    @app.post("/v1/trajectory/predict", openapi_extra=_body_schema(PredictTrajectoriesIn))
    async def trajectory_predict(request: Request, x_timeout_ms: str | None = Header(default=None)) -> dict:
        return await handle("trajectory", request, x_timeout_ms, PredictTrajectoriesIn, pb.PredictTrajectoriesRequest,
                            traj_request, predictor.predict_trajectories, convert.trajectory_response_to_proto)

    @app.post("/v1/trajectory/reconstruct", openapi_extra=_body_schema(ReconstructTrajectoriesIn))
    async def trajectory_reconstruct(request: Request, x_timeout_ms: str | None = Header(default=None)) -> dict:
        def to_request(msg):
            return convert.reconstruct_request_from_proto(msg, predictor.trajectory_sample_config(), predictor.maps,
                                                          predictor.settings)

        return await handle("trajectory", request, x_timeout_ms, ReconstructTrajectoriesIn,
                            pb.ReconstructTrajectoriesRequest, to_request, predictor.reconstruct_trajectories,
                            convert.reconstruct_response_to_proto)

    @app.get("/v1/image/info")
    async def image_info() -> dict:
        return convert.proto_to_json(convert.model_info_to_proto(predictor.image_info()))

    @app.post("/v1/image/predict", openapi_extra=_body_schema(PredictImagesIn))
    async def image_predict(request: Request, x_timeout_ms: str | None = Header(default=None)) -> dict:
        def to_request(msg):
            return convert.image_sample_request_from_proto(msg, predictor.image_attribute_names(),
                                                           predictor.image_info()["image_methods"], predictor.settings)

        return await handle("image", request, x_timeout_ms, PredictImagesIn, pb.PredictImagesRequest, to_request,
                            predictor.sample_images, convert.image_response_to_proto)

    @app.post("/v1/image/reconstruct", openapi_extra=_body_schema(ReconstructImagesIn))
    async def image_reconstruct(request: Request, x_timeout_ms: str | None = Header(default=None)) -> dict:
        def to_request(msg):
            return convert.image_reconstruct_request_from_proto(msg, predictor.image_attribute_names(),
                                                                predictor.settings)

        return await handle("image", request, x_timeout_ms, ReconstructImagesIn, pb.ReconstructImagesRequest,
                            to_request, predictor.reconstruct_image, convert.image_reconstruct_response_to_proto)


def _add_demo_routes(app: FastAPI, predictor: Predictor, scenes: list[dict]) -> None:
    """The demo page's scene list and scenes (each with the map polylines to draw)."""

    @app.get("/v1/demo/scenes")
    async def demo_scenes_list() -> list[dict]:
        return [{"index": i, "title": s.get("title", f"scene {i}")} for i, s in enumerate(scenes)]

    @app.get("/v1/demo/scenes/{index}")
    async def demo_scene(index: int) -> dict:
        if not 0 <= index < len(scenes):
            raise InvalidRequest("index", f"{index} is not a demo scene (0 to {len(scenes) - 1})")
        request = scenes[index]["request"]
        return {"title": scenes[index].get("title", ""), "request": request,
                "polylines": _polylines_to_draw(predictor, request)}
