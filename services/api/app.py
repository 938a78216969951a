"""The HTTP gateway: ``create_app(settings, holder, bus)`` assembles the routes (:mod:`services.api.routes`:
``GET /healthz``, ``GET /readyz``, ``GET /metrics``, ``GET /v1/model``, ``POST /v1/estimate``,
``POST /v1/estimate/keypoints``, ``POST /v1/learn``; :mod:`services.api.exports`: ``GET /v1/model/urdf``,
``/v1/model/urdf.zip``, ``/v1/model/mjcf``, ``/v1/model/report``; :mod:`services.api.versions`: ``GET /v1/models``,
``GET /v1/models/{version}``, ``POST /v1/models/{version}/current``) behind the front door
(:mod:`services.api.limits`: the API key, body sizes, media types, request counts)."""

from __future__ import annotations

from fastapi import FastAPI

from services.api.exports import Exports, files
from services.api.gateway import ModelHolder
from services.api.limits import Limits
from services.api.registry import Registry
from services.api.routes import MEDIA_TYPES, InFlight, Metrics, Runs, probes, v1
from services.api.settings import ApiSettings
from services.api.versions import versions_router


def create_app(
    settings: ApiSettings, holder: ModelHolder, bus: Runs | None = None, registry: Registry | None = None
) -> FastAPI:
    """The gateway's routes over ``holder``'s current model; with a ``bus``, estimates go out on
    ``obik/joints`` and ``POST /v1/learn`` starts learning runs; with a ``registry``, the model's versions are
    listed and one can be made current again (else those routes answer 503)."""
    app = FastAPI(title="obik gateway", version="0.1.0")
    versions = versions_router()
    app.include_router(probes)
    app.include_router(v1)
    app.include_router(files)
    app.include_router(versions)
    app.state.settings = settings
    app.state.holder = holder
    app.state.bus = bus
    app.state.registry = registry
    app.state.metrics = metrics = Metrics.create()
    app.state.in_flight = InFlight(settings.max_in_flight)
    app.state.exports = Exports()
    app.add_middleware(
        Limits,
        max_body_bytes=settings.max_body_bytes,
        requests=metrics.requests,
        media_types=MEDIA_TYPES,
        paths=[
            route.path
            for route in [*probes.routes, *v1.routes, *files.routes, *versions.routes, *app.routes]
            if hasattr(route, "path")
        ],
        api_key=settings.api_key,
    )
    return app
