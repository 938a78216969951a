"""The HTTP gateway: ``create_app(settings, holder, bus, registry, others)`` assembles the routes
(:mod:`services.api.routes`: ``GET /healthz``, ``GET /readyz``, ``GET /metrics``, ``GET /v1/model``,
``POST /v1/estimate``, ``POST /v1/estimate/keypoints``, ``POST /v1/learn``; :mod:`services.api.exports`:
``GET /v1/model/urdf``, ``/v1/model/urdf.zip``, ``/v1/model/mjcf``, ``/v1/model/report``;
:mod:`services.api.versions`: ``GET /v1/models``, ``GET /v1/models/{version}``,
``POST /v1/models/{version}/current``) for the default mechanism under ``/v1`` and for every mechanism under
``/v1/mechanisms/{mechanism}`` (:mod:`services.api.mechanisms`, ``GET /v1/mechanisms`` listing them) behind the
front door (:mod:`services.api.limits`: the API key, body sizes, media types, request counts)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from fastapi import Depends, FastAPI

from services.api.estimates import Estimates, HereEstimates
from services.api.exports import Exports, files
from services.api.gateway import ModelHolder
from services.api.limits import Limits
from services.api.mechanisms import PREFIX, REFUSALS, Mechanism, Mechanisms, Runs, listing, named_mechanism
from services.api.registry import Registry
from services.api.routes import MEDIA_TYPES, InFlight, Metrics, probes, v1
from services.api.settings import ApiSettings
from services.api.versions import versions

MECHANISM_ROUTES = (v1, files, versions)  # each mechanism's, under /v1 (the default one's) and under PREFIX


def create_app(
    settings: ApiSettings,
    holder: ModelHolder,
    bus: Runs | None = None,
    registry: Registry | None = None,
    others: Sequence[Mechanism] = (),
    estimates: Estimates | None = None,
) -> FastAPI:
    """The gateway's routes over the default mechanism (named first in ``settings.mechanisms``): ``holder``'s
        current model; with a ``bus``, estimates go out on ``obik/joints`` and ``POST /v1/learn`` starts learning
        runs; with a ``registry``, the model's versions are listed and one can be made current again (else those
        routes answer 503). ``others``: the other mechanisms served, each with its own. ``estimates``: where the default
    mechanism's image sets are estimated (None: in this process; ``others`` each say theirs)."""
    served = [Mechanism(settings.mechanisms[0], holder, bus, registry, estimates=estimates), *others]
    here = [replace(m, estimates=m.estimates or HereEstimates(m.holder, settings.max_file_bytes)) for m in served]
    mechanisms = Mechanisms(here)
    app = FastAPI(title="obik gateway", version="0.1.0")
    app.include_router(probes)
    app.include_router(listing)
    for router in MECHANISM_ROUTES:
        app.include_router(router, prefix="/v1")
    for router in MECHANISM_ROUTES:
        named = [Depends(named_mechanism)]
        app.include_router(router, prefix=PREFIX, tags=["mechanisms"], dependencies=named, responses=REFUSALS)
    mounted = [("", probes), ("", listing), *((p, r) for p in ("/v1", PREFIX) for r in MECHANISM_ROUTES)]
    app.state.settings = settings
    app.state.mechanisms = mechanisms
    app.state.metrics = metrics = Metrics.create()
    app.state.in_flight = InFlight(settings.max_in_flight)
    app.state.exports = {m.name: Exports() for m in mechanisms}
    app.add_middleware(
        Limits,
        max_body_bytes=settings.max_body_bytes,
        requests=metrics.requests,
        media_types=MEDIA_TYPES,
        paths=[
            *(prefix + route.path for prefix, router in mounted for route in router.routes if hasattr(route, "path")),
            *(route.path for route in app.routes if hasattr(route, "path")),  # the docs'
        ],
        api_key=settings.api_key,
    )
    return app
