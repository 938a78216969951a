"""The gateway's routes. What they need comes through dependencies on ``request.app.state`` (set by
:func:`services.api.app.create_app`): the settings, the request's mechanism
(:func:`~services.api.mechanisms.mechanism_dep`: its model holder, its bus, ``Runs``, None without one), the
metrics and the estimates in flight. The :data:`v1` routes are mounted twice: under ``/v1`` for the default
mechanism and under ``/v1/mechanisms/{mechanism}`` for each. CPU-bound estimation runs in the thread pool, so the
health endpoints stay responsive. Errors are JSON ``{"detail": ...}``."""

from __future__ import annotations

import contextlib
import json
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Annotated, Any

import msgspec
from fastapi import APIRouter, Depends, Header, HTTPException, Request
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.concurrency import run_in_threadpool

from services.api.errors import GatewayError
from services.api.estimates import Files, Refused
from services.api.gateway import LIVE_STREAM, KeypointObservation, ModelHolder, StreamsFull
from services.api.mechanisms import PREFIX, Mechanisms, Runs, mechanism_dep
from services.api.multipart import FormError, form_files
from services.api.schemas import EstimateResponse, KeypointsRequest, LearnBody
from services.api.settings import ApiSettings
from services.estimation.image_sets import estimate_keypoints
from services.structure.model_codec import Model
from shared.codec import json_number
from shared.messages import InvalidName, JointState, LearnRequest, check_name

IMAGES = "/estimate"
KEYPOINTS = "/estimate/keypoints"
LEARN = "/learn"
MEDIA_TYPES = {
    prefix + path: kind
    for prefix in ("/v1", PREFIX)
    for path, kind in {IMAGES: "multipart/form-data", KEYPOINTS: "application/json", LEARN: "application/json"}.items()
}
STREAM_HEADER = (
    "the client's stream of image sets, a name of 1-64 letters, digits, '_', '.', '-' (else 422): each stream is "
    "followed from where its last image set left off, until it has had no image set for API_STREAM_IDLE_S; a new "
    "stream while API_MAX_STREAMS are live gets 429. Without it, the image set is a cold start: estimated from "
    "itself alone, continuing no stream"
)


@dataclass(frozen=True)
class Metrics:
    registry: CollectorRegistry
    requests: Counter
    latency: Histogram
    version: Gauge
    rejected: Gauge

    @classmethod
    def create(cls) -> Metrics:
        r = CollectorRegistry()
        return cls(
            r,
            Counter("obik_requests_total", "HTTP requests", ["route", "status"], registry=r),
            Histogram("obik_estimate_seconds", "estimate latency", registry=r),
            Gauge("obik_model_info", "the model served (label: version)", ["version"], registry=r),
            Gauge("obik_bus_rejected_total", "bus samples refused, by key", ["key"], registry=r),
        )


class InFlight:
    """At most ``limit`` estimates at once; beyond it a 503 instead of a growing latency."""

    def __init__(self, limit: int) -> None:
        self.limit, self._n, self._lock = limit, 0, threading.Lock()

    @contextmanager
    def slot(self) -> Iterator[None]:
        with self._lock:
            if self._n >= self.limit:
                raise HTTPException(
                    503, "busy: too many estimates in flight, retry shortly", headers={"Retry-After": "1"}
                )
            self._n += 1
        try:
            yield
        finally:
            with self._lock:
                self._n -= 1


def _state(request: Request, name: str) -> Any:
    return getattr(request.app.state, name)


def settings_dep(request: Request) -> ApiSettings:
    return _state(request, "settings")


def holder_dep(request: Request) -> ModelHolder:
    return mechanism_dep(request).holder


def bus_dep(request: Request) -> Runs | None:
    return mechanism_dep(request).bus


def metrics_dep(request: Request) -> Metrics:
    return _state(request, "metrics")


def model_dep(holder: Annotated[ModelHolder, Depends(holder_dep)]) -> Model:
    """The model now served; a request keeps it even if a new one is swapped in meanwhile."""
    model = holder.get()
    if model is None:
        raise HTTPException(503, "no model yet: learn one first", headers={"Retry-After": "5"})
    return model


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise HTTPException(422, f"duplicate fields in the JSON body: {sorted({k for k in keys if keys.count(k) > 1})}")
    return dict(pairs)


async def no_duplicate_keys(request: Request) -> None:
    """422 for a JSON body that names a field twice (JSON parsers keep the last silently)."""
    with contextlib.suppress(ValueError):  # not JSON: the body's own validation answers it
        json.loads(await request.body(), object_pairs_hook=_unique_keys)


Settings = Annotated[ApiSettings, Depends(settings_dep)]
Holder = Annotated[ModelHolder, Depends(holder_dep)]
Bus = Annotated["Runs | None", Depends(bus_dep)]
Measures = Annotated[Metrics, Depends(metrics_dep)]
Served = Annotated[Model, Depends(model_dep)]

probes = APIRouter()
v1 = APIRouter()  # mounted under /v1 and under /v1/mechanisms/{mechanism}


@probes.get("/healthz")
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@probes.get("/readyz")
def readyz(holder: Holder) -> JSONResponse:
    model = holder.get()
    if model is None:
        return JSONResponse({"detail": "no model loaded"}, status_code=503, headers={"Retry-After": "5"})
    return JSONResponse({"status": "ready", "version": model.version})


@probes.get("/metrics")
def metrics(request: Request, holder: Holder, measures: Measures) -> Response:
    model = holder.get()
    if model is not None:
        measures.version.labels(model.version).set(1)
    mechanisms: Mechanisms = _state(request, "mechanisms")
    for m in mechanisms:  # each mechanism's keys are its own
        for key, n in (m.bus.rejected() if m.bus is not None else {}).items():
            measures.rejected.labels(key).set(n)
    return Response(generate_latest(measures.registry), media_type=CONTENT_TYPE_LATEST)


@v1.get("/model")
def get_model(holder: Holder, bus: Bus) -> dict[str, Any]:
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


@v1.post(LEARN, status_code=202, dependencies=[Depends(no_duplicate_keys)])
def start_learning(body: LearnBody, bus: Bus) -> dict[str, str]:
    if bus is None:
        raise HTTPException(503, "no bus: this gateway serves a model from disk and cannot learn")
    if (run := bus.learning()) is not None:
        raise HTTPException(409, f"run {run.run_id} is still learning")
    run_id = uuid.uuid4().hex[:8]
    request = LearnRequest(
        run_id=run_id,
        trajectory=body.trajectory,
        frames=body.frames,
        static_frames=body.static_frames,
        force=body.force,
    )
    if (why := bus.start_run(request)) is not None:
        raise HTTPException(409 if "already" in why else 503, why)
    return {"run_id": run_id}


def _answer(state: JointState, measures: Metrics, bus: Runs | None) -> dict[str, Any]:
    measures.latency.observe(state.latency_ms / 1000)
    if bus is not None:
        bus.publish(state)
    out = msgspec.structs.asdict(state)
    out["position"] = [json_number(v) for v in state.position]
    out["residual_mm"] = json_number(state.residual_mm)
    return out


async def _files(request: Request) -> Files:
    try:
        return await form_files(request.headers.get("content-type", ""), request.stream())
    except FormError as exc:
        raise HTTPException(422, str(exc)) from exc


@v1.post(IMAGES, response_model=EstimateResponse)
async def estimate_from_images(
    request: Request,
    response: Response,
    holder: Holder,
    settings: Settings,
    measures: Measures,
    bus: Bus,
    x_obik_stream: Annotated[str | None, Header(description=STREAM_HEADER)] = None,
) -> dict[str, Any]:
    """Multipart ``rgb_<camera_id>`` (PNG or JPEG) and ``depth_<camera_id>`` (16-bit PNG, mm) for some or all of
    the model's cameras. Each stream of image sets (header ``X-Obik-Stream``) is followed on its own, from where its
    last image set left off; an image set without a stream is a cold start, estimated from itself alone. Where
    estimate workers estimate the image sets (``API_ESTIMATE_WORKERS=bus``), the header ``X-Obik-Worker`` of the
    answer names the one that did."""
    started = time.perf_counter()
    arrival = holder.arrival()
    served = holder.served()
    if served is None:
        raise HTTPException(503, "no model yet: learn one first", headers={"Retry-After": "5"})
    try:
        stream = None if x_obik_stream is None else check_name("stream", x_obik_stream)
        if stream == LIVE_STREAM:
            raise InvalidName(f"stream {stream!r} is the live simulator's: name another")
        if stream is not None:
            holder.admit(stream)
    except InvalidName as exc:
        raise HTTPException(422, str(exc)) from exc
    except StreamsFull as exc:
        raise HTTPException(429, str(exc), headers={"Retry-After": str(round(settings.stream_idle_s))}) from exc
    files = await _files(request)
    estimates = mechanism_dep(request).estimates
    assert estimates is not None  # create_app gives every mechanism its estimates
    with _state(request, "in_flight").slot():
        try:  # decoding and estimating run in worker threads (or processes): health endpoints answer meanwhile
            state, worker = await run_in_threadpool(estimates.estimate, served, files, stream, started, arrival)
        except Refused as exc:
            retry = {} if exc.retry_after is None else {"Retry-After": str(exc.retry_after)}
            raise HTTPException(exc.status, exc.message, headers=retry) from exc
    if worker is not None:
        response.headers["X-Obik-Worker"] = worker
    return _answer(state, measures, bus)


@v1.post(KEYPOINTS, response_model=EstimateResponse, dependencies=[Depends(no_duplicate_keys)])
def estimate(body: KeypointsRequest, model: Served, measures: Measures, bus: Bus) -> dict[str, Any]:
    try:
        obs = KeypointObservation.parse(body.points, model)
        state = estimate_keypoints(model, obs.points, obs.seen)
    except GatewayError as exc:
        raise HTTPException(422, str(exc)) from exc
    return _answer(state, measures, bus)
