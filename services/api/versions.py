"""The model registry's routes (:mod:`services.api.registry`): ``GET {prefix}/models`` lists the kept versions,
``GET {prefix}/models/{version}`` answers one version's ``model.json``, ``POST {prefix}/models/{version}/current``
makes a kept version current again (a rollback). The routes are mounted under ``/v1`` (the default mechanism's
registry) and under ``/v1/mechanisms/{mechanism}`` (that mechanism's,
:func:`~services.api.mechanisms.mechanism_dep`)."""

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Request
from fastapi.responses import JSONResponse

from services.api.mechanisms import mechanism_dep
from services.api.registry import Registry, RegistryUnavailable
from services.api.routes import Holder, Settings
from services.api.schemas import CurrentVersion, ModelVersionList
from services.structure.model_codec import ModelError
from services.structure.store import UnknownVersion
from shared.messages import NAME_PATTERN, InvalidName, check_name

VERSION = Path(description="a model version, as GET /v1/models lists them (1-64 letters, digits, '_', '.', '-')")
REFUSALS: dict[int | str, dict[str, Any]] = {
    404: {"description": "no such version is kept"},
    409: {"description": "the version is kept but cannot be read"},
    422: {"description": f"not a version name ({NAME_PATTERN})"},
    503: {"description": "no registry answers: no bus yet, or no structure service on it"},
}


def registry_dep(request: Request) -> Registry:
    """The registry of the request's mechanism; 503 where the gateway has none."""
    registry = mechanism_dep(request).registry
    if registry is None:
        raise HTTPException(503, "this gateway has no model registry")
    return registry


@contextmanager
def _refusals() -> Iterator[None]:
    """The registry's refusals as HTTP answers: 422, 404, 409, 503."""
    try:
        yield
    except InvalidName as exc:
        raise HTTPException(422, str(exc)) from exc
    except UnknownVersion as exc:
        raise HTTPException(404, str(exc)) from exc
    except ModelError as exc:
        raise HTTPException(409, f"the version is kept but cannot be read: {exc}") from exc
    except RegistryUnavailable as exc:
        raise HTTPException(503, str(exc), headers={"Retry-After": "5"}) from exc


versions = APIRouter(tags=["model registry"])  # mounted under /v1 and under /v1/mechanisms/{mechanism}
Reg = Annotated[Registry, Depends(registry_dep)]
Version = Annotated[str, VERSION]


@versions.get("/models", response_model=ModelVersionList, responses=REFUSALS)
def list_versions(reg: Reg) -> dict[str, Any]:
    """Every kept model version, newest first: the newest ``keep`` (``STRUCTURE_MAX_VERSIONS``, 20) and the
    current one."""
    with _refusals():
        listed = reg.versions()
    current = next((v.version for v in listed.versions if v.current), None)
    entries = [
        {"version": v.version, "created": v.created, "current": v.current, "bodies": v.bodies, "joints": v.joints}
        for v in listed.versions
    ]
    return {"current": current, "keep": listed.keep, "versions": entries}


@versions.get("/models/{version}", responses=REFUSALS)
def get_version(version: Version, reg: Reg) -> dict[str, Any]:
    """A kept version's ``model.json`` (the contract's model format)."""
    with _refusals():
        return reg.doc(check_name("model version", version))


@versions.post(
    "/models/{version}/current",
    response_model=CurrentVersion,
    responses={**REFUSALS, 202: {"model": CurrentVersion, "description": "current, not yet served here"}},
)
def make_current(
    version: Version,
    reg: Reg,
    held: Holder,
    configured: Settings,
) -> JSONResponse:
    """Make a kept version the current model again (a rollback; no version is removed). It is made current
    on disk first (a restart serves it); 200 once this gateway estimates with it, 202 where it does not yet
    within ``API_REGISTRY_TIMEOUT_S`` (its publication on ``obik/model`` is on its way, or a newer model
    replaced it meanwhile)."""
    with _refusals():
        made = reg.make_current(check_name("model version", version))
    serving = held.wait_serving(made.version, configured.registry_timeout_s)
    return JSONResponse({"version": made.version, "serving": serving}, status_code=200 if serving else 202)
