"""The HTTP gateway: ``create_app(settings, holder)``. Routes: ``GET /healthz``, ``GET /readyz``,
``GET /metrics`` (Prometheus), ``GET /v1/model``, ``POST /v1/estimate/keypoints`` (JSON 3D keypoints),
``POST /v1/estimate`` (multipart image sets), ``POST /v1/learn``. Errors are JSON ``{"detail": ...}`` with a 4xx
(503 while no model, no bus, or too many estimates in flight). CPU-bound estimation runs in the thread pool,
so the health endpoints stay responsive."""

from __future__ import annotations

import math
import threading
import time
import uuid
from typing import Annotated, Any, Protocol

import msgspec
import numpy as np
from fastapi import Depends, FastAPI, Header, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.api.gateway import (
    GatewayError,
    KeypointObservation,
    ModelHolder,
    TooLarge,
    WrongType,
    estimate_image_set,
    estimate_keypoints,
)
from services.api.settings import ApiSettings
from services.structure.model import Model
from shared.messages import JointState, LearnRequest, RunStatus


class KeypointsRequest(BaseModel):
    points: list[list[float] | None] = Field(description="one [x, y, z] (world metres) or null per model keypoint")


class EstimateResponse(BaseModel):
    model_version: str
    name: list[str]
    position: list[float | None]
    type: list[str]
    residual_mm: float | None
    latency_ms: float
    bodies_seen: list[int]
    bodies_missing: list[int]


IMAGES = "/v1/estimate"
KEYPOINTS = "/v1/estimate/keypoints"
JSON_ROUTES = (KEYPOINTS, "/v1/learn")


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


class LearnBody(BaseModel):
    trajectory: str = "multisine"
    frames: int = Field(150, gt=0, le=5000)
    static_frames: int = Field(40, ge=0, le=1000)


class Runs(Protocol):
    """What the routes need of the bus: joint estimates out, learning runs started and followed."""

    def publish(self, state: JointState) -> None: ...
    def learning(self) -> RunStatus | None: ...
    def last_failure(self) -> RunStatus | None: ...
    def start_run(self, request: LearnRequest) -> str | None: ...


class Limits:
    """Pure ASGI middleware (no per-chunk hops through a stream, as ``BaseHTTPMiddleware`` makes for a
    megabyte-sized upload): 413 for a body over ``max_body_bytes``, told by its Content-Length or counted as it
    streams in (a chunked upload has none); 415 for a POST to a route that takes another content type; every
    answer counted by route and status."""

    def __init__(self, app: ASGIApp, max_body_bytes: int, requests: Counter) -> None:
        self.app, self.max_body_bytes, self.requests = app, max_body_bytes, requests

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path, status = scope["path"], 500
        refusal = self._refusal(scope)

        async def counted(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_body_bytes:  # the routes' exception handling answers it
                raise HTTPException(413, self._too_large)
            return message

        try:
            await (refusal or self.app)(scope, limited, counted)
        finally:
            self.requests.labels(path, str(status)).inc()

    @property
    def _too_large(self) -> str:
        return f"request body over {self.max_body_bytes} bytes"

    def _refusal(self, scope: Scope) -> JSONResponse | None:
        headers = Headers(scope=scope)
        size = headers.get("content-length")
        if size is not None and size.isdigit() and int(size) > self.max_body_bytes:
            return JSONResponse({"detail": self._too_large}, 413)
        kind, path = headers.get("content-type", ""), scope["path"]
        if scope["method"] == "POST" and path == IMAGES and not kind.startswith("multipart/form-data"):
            return JSONResponse({"detail": f"{path} takes multipart/form-data, not {kind or 'nothing'}"}, 415)
        if scope["method"] == "POST" and path in JSON_ROUTES and not kind.startswith("application/json"):
            return JSONResponse({"detail": f"{path} takes application/json, not {kind or 'nothing'}"}, 415)
        return None


def create_app(settings: ApiSettings, holder: ModelHolder, bus: Runs | None = None) -> FastAPI:
    """The gateway's routes over ``holder``'s current model; with a ``bus``, estimates go out on
    ``obik/joints`` and ``POST /v1/learn`` starts learning runs."""
    app = FastAPI(title="obik gateway", version="0.1.0")
    registry = CollectorRegistry()
    requests = Counter("obik_requests_total", "HTTP requests", ["route", "status"], registry=registry)
    latency = Histogram("obik_estimate_seconds", "estimate latency", registry=registry)
    version = Gauge("obik_model_info", "the model served (label: version)", ["version"], registry=registry)

    app.add_middleware(Limits, max_body_bytes=settings.max_body_bytes, requests=requests)

    def authorised(authorization: Annotated[str | None, Header()] = None) -> None:
        if settings.api_key is None:
            return
        if authorization != f"Bearer {settings.api_key}":
            raise HTTPException(401, "missing or wrong API key: send Authorization: Bearer <key>")

    def model_or_503() -> Model:
        model = holder.get()
        if model is None:
            raise HTTPException(503, "no model yet: learn one first", headers={"Retry-After": "5"})
        return model

    @app.get("/healthz")
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz")
    def readyz() -> JSONResponse:
        model = holder.get()
        if model is None:
            return JSONResponse({"detail": "no model loaded"}, status_code=503, headers={"Retry-After": "5"})
        return JSONResponse({"status": "ready", "version": model.version})

    @app.get("/metrics")
    def metrics() -> Response:
        model = holder.get()
        if model is not None:
            version.labels(model.version).set(1)
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    @app.get("/v1/model", dependencies=[Depends(authorised)])
    def get_model() -> dict[str, Any]:
        model = holder.get()
        run = bus.learning() if bus is not None else None
        failure = bus.last_failure() if bus is not None else None
        extra: dict[str, Any] = {}
        if run is not None:
            extra["run"] = {"run_id": run.run_id, "service": run.service, "stage": run.stage, "message": run.message}
        if failure is not None:
            extra["last_failure"] = {"run_id": failure.run_id, "service": failure.service, "message": failure.message}
        if run is not None:
            return {"state": "learning", "version": model.version if model else None, **extra}
        if model is None:
            return {"state": "none", "version": None, **extra}
        return {"state": "ready", **model.doc, **extra}

    @app.post("/v1/learn", dependencies=[Depends(authorised)], status_code=202)
    def start_learning(body: LearnBody) -> dict[str, str]:
        if bus is None:
            raise HTTPException(503, "no bus: this gateway serves a model from disk and cannot learn")
        if (run := bus.learning()) is not None:
            raise HTTPException(409, f"run {run.run_id} is still learning")
        run_id = uuid.uuid4().hex[:8]
        why = bus.start_run(
            LearnRequest(
                run_id=run_id, trajectory=body.trajectory, frames=body.frames, static_frames=body.static_frames
            )
        )
        if why is not None:
            raise HTTPException(409 if "already" in why else 503, why)
        return {"run_id": run_id}

    in_flight = 0
    in_flight_lock = threading.Lock()

    @app.post(IMAGES, dependencies=[Depends(authorised)], response_model=EstimateResponse)
    async def estimate_from_images(request: Request) -> dict[str, Any]:
        """Multipart ``rgb_<camera_id>`` (PNG or JPEG) and ``depth_<camera_id>`` (16-bit PNG, mm) for some or
        all of the model's cameras."""
        nonlocal in_flight
        started = time.perf_counter()
        arrival = holder.arrival()
        served = holder.served()
        if served is None:
            raise HTTPException(503, "no model yet: learn one first", headers={"Retry-After": "5"})
        form = await request.form(max_files=64, max_fields=64)
        files = {}
        for field, value in form.multi_items():
            if isinstance(value, str):
                raise HTTPException(422, f"field {field!r} must be a file")
            files[field] = (await value.read(), value.content_type)
        with in_flight_lock:
            if in_flight >= settings.max_in_flight:
                raise HTTPException(
                    503, "busy: too many estimates in flight, retry shortly", headers={"Retry-After": "1"}
                )
            in_flight += 1
        try:  # decoding and estimating run in worker threads: health endpoints answer meanwhile
            last = holder.last(served.model.version)
            state, sightings = await run_in_threadpool(
                estimate_image_set, served, files, settings.max_file_bytes, last, started
            )
        except TooLarge as exc:
            raise HTTPException(413, str(exc)) from exc
        except WrongType as exc:
            raise HTTPException(415, str(exc)) from exc
        except GatewayError as exc:
            raise HTTPException(422, str(exc)) from exc
        finally:
            with in_flight_lock:
                in_flight -= 1
        holder.remember(served.model.version, np.array([p for p in state.position], float), sightings, arrival)
        return _answer(state)

    def _answer(state: JointState) -> dict[str, Any]:
        latency.observe(state.latency_ms / 1000)
        if bus is not None:
            bus.publish(state)
        out = msgspec.structs.asdict(state)
        out["position"] = [_finite(v) for v in state.position]
        out["residual_mm"] = _finite(state.residual_mm)
        return out

    @app.post(KEYPOINTS, dependencies=[Depends(authorised)], response_model=EstimateResponse)
    def estimate(body: KeypointsRequest) -> dict[str, Any]:
        model = model_or_503()  # the request keeps this model even if a new one is swapped in meanwhile
        try:
            state = estimate_keypoints(model, KeypointObservation.parse(body.points, model))
        except GatewayError as exc:
            raise HTTPException(422, str(exc)) from exc
        return _answer(state)

    return app
