"""The REST demo: FastAPI routes mirroring the gRPC contract, health/readiness, /metrics and the web page.

Every route is a thin adapter: a pydantic body (schemas.py) -> the proto message (json_format) -> service.convert ->
the shared Predictor (the same in-process batcher gRPC uses) -> proto -> JSON. Errors map through service.errors.
When the settings enable gRPC too, the gRPC server lives inside this app's lifespan (one process, one batcher).
"""

from __future__ import annotations

import json
import logging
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

from model.trajectory.serving import MAP_TYPES
from service import convert, metrics
from service.errors import InvalidRequest, ServiceError, http_status
from service.page import PAGE_HTML
from service.predictor import Predictor
from service.schemas import (
    PredictImagesIn,
    PredictTrajectoriesIn,
    ReconstructImagesIn,
    ReconstructTrajectoriesIn,
    body_dict,
)

log = logging.getLogger(__name__)
DRAW_RADIUS_M = 60.0  # map polylines returned with a demo scene: within this distance of an agent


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
    """The FastAPI app over `predictor`; starts (warms up) the predictor, and the gRPC server if given."""

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        if grpc_server is not None:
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
    scenes = list(demo_scenes or [])

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError):
        body: dict[str, Any] = {"detail": str(exc)}
        if isinstance(exc, InvalidRequest):
            body["field"] = exc.field
        return JSONResponse(body, status_code=http_status(exc))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError):
        # without the offending input: it may hold NaN, which JSON cannot carry
        errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
                  for e in exc.errors()]
        field = ".".join(str(x) for x in errors[0]["loc"][1:]) if errors else "body"
        return JSONResponse({"detail": errors, "field": field}, status_code=422)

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

    def deadline(timeout_ms: float | None) -> float | None:
        return None if timeout_ms is None else time.monotonic() + timeout_ms / 1000.0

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

    @app.get("/v1/trajectory/info")
    async def trajectory_info() -> dict:
        return convert.proto_to_json(convert.model_info_to_proto(predictor.trajectory_info()))

    @app.post("/v1/trajectory/predict")
    async def trajectory_predict(body: PredictTrajectoriesIn,
                                 x_timeout_ms: float | None = Header(default=None)) -> dict:
        received = time.monotonic()
        msg = convert.proto_from_json(body_dict(body), pb.PredictTrajectoriesRequest)
        req = convert.trajectory_request_from_proto(msg, predictor.trajectory_sample_config(), predictor.maps,
                                                    predictor.settings)
        resp = await predictor.predict_trajectories(req, received, deadline(x_timeout_ms))
        return convert.proto_to_json(convert.trajectory_response_to_proto(resp))

    @app.post("/v1/trajectory/reconstruct")
    async def trajectory_reconstruct(body: ReconstructTrajectoriesIn,
                                     x_timeout_ms: float | None = Header(default=None)) -> dict:
        received = time.monotonic()
        msg = convert.proto_from_json(body_dict(body), pb.ReconstructTrajectoriesRequest)
        req = convert.reconstruct_request_from_proto(msg, predictor.trajectory_sample_config(), predictor.maps,
                                                     predictor.settings)
        resp = await predictor.reconstruct_trajectories(req, received, deadline(x_timeout_ms))
        return convert.proto_to_json(convert.reconstruct_response_to_proto(resp))

    @app.get("/v1/image/info")
    async def image_info() -> dict:
        return convert.proto_to_json(convert.model_info_to_proto(predictor.image_info()))

    @app.post("/v1/image/predict")
    async def image_predict(body: PredictImagesIn, x_timeout_ms: float | None = Header(default=None)) -> dict:
        received = time.monotonic()
        names = predictor.image_attribute_names()
        msg = convert.proto_from_json(body_dict(body), pb.PredictImagesRequest)
        req = convert.image_sample_request_from_proto(msg, names,
                                                      predictor.image_info()["image_methods"], predictor.settings)
        resp = await predictor.sample_images(req, received, deadline(x_timeout_ms))
        return convert.proto_to_json(convert.image_response_to_proto(resp))

    @app.post("/v1/image/reconstruct")
    async def image_reconstruct(body: ReconstructImagesIn,
                                x_timeout_ms: float | None = Header(default=None)) -> dict:
        received = time.monotonic()
        names = predictor.image_attribute_names()
        msg = convert.proto_from_json(body_dict(body), pb.ReconstructImagesRequest)
        req = convert.image_reconstruct_request_from_proto(msg, names, predictor.settings)
        resp = await predictor.reconstruct_image(req, received, deadline(x_timeout_ms))
        return convert.proto_to_json(convert.image_reconstruct_response_to_proto(resp))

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

    return app
