"""The HTTP gateway: ``create_app(settings, holder)``. Routes: ``GET /healthz``, ``GET /readyz``,
``GET /v1/model``, ``POST /v1/estimate/keypoints`` (JSON 3D keypoints). Errors are JSON ``{"detail": ...}``
with a 4xx; the image endpoint and metrics are not built yet."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Annotated, Any

import msgspec
from fastapi import Depends, FastAPI, Header, HTTPException, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from services.api.gateway import GatewayError, KeypointObservation, ModelHolder, estimate_keypoints
from services.api.settings import ApiSettings
from services.structure.model import Model
from shared.messages import JointState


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


KEYPOINTS = "/v1/estimate/keypoints"


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def create_app(
    settings: ApiSettings, holder: ModelHolder, publish: Callable[[JointState], None] | None = None
) -> FastAPI:
    """The gateway's routes over ``holder``'s current model; ``publish`` (the bus's ``obik/joints``) receives
    every estimate."""
    app = FastAPI(title="obik gateway", version="0.1.0")

    @app.middleware("http")
    async def limits(request: Request, call_next: Any) -> Any:
        size = request.headers.get("content-length")
        if size is not None and size.isdigit() and int(size) > settings.max_body_bytes:
            return JSONResponse({"detail": f"request body over {settings.max_body_bytes} bytes"}, status_code=413)
        kind = request.headers.get("content-type", "")
        if request.method == "POST" and request.url.path == KEYPOINTS and not kind.startswith("application/json"):
            return JSONResponse(
                {"detail": f"{KEYPOINTS} takes application/json, not {kind or 'nothing'}"}, status_code=415
            )
        return await call_next(request)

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

    @app.get("/v1/model", dependencies=[Depends(authorised)])
    def get_model() -> dict[str, Any]:
        model = holder.get()
        if model is None:
            return {"state": "none", "version": None}
        return {"state": "ready", **model.doc}

    @app.post(KEYPOINTS, dependencies=[Depends(authorised)], response_model=EstimateResponse)
    def estimate(body: KeypointsRequest) -> dict[str, Any]:
        model = model_or_503()  # the request keeps this model even if a new one is swapped in meanwhile
        try:
            state = estimate_keypoints(model, KeypointObservation.parse(body.points, model))
        except GatewayError as exc:
            raise HTTPException(422, str(exc)) from exc
        if publish is not None:
            publish(state)
        out = msgspec.structs.asdict(state)
        out["position"] = [_finite(v) for v in state.position]
        out["residual_mm"] = _finite(state.residual_mm)
        return out

    return app
