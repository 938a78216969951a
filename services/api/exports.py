"""The served model as files: for robot tools (:mod:`services.structure.export`) ``GET /v1/model/urdf``,
``GET /v1/model/urdf.zip`` (the URDF with the meshes it names, ``robot.urdf`` and ``robot_body_<id>.stl``) and
``GET /v1/model/mjcf`` (meshes inline); for people ``GET /v1/model/report`` (:mod:`services.structure.report`,
one HTML page with its images inline; the dendrogram and the dissimilarity matrix need the learning's arrays,
which a model on the bus does not carry: ``obik report`` draws them from a model directory). Each built once per
model version, on first request (per mechanism: the routes are mounted under ``/v1`` and
``/v1/mechanisms/{mechanism}``); 503 without a model, like the estimates."""

from __future__ import annotations

import io
import threading
import zipfile
from dataclasses import dataclass

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from services.api.mechanisms import mechanism_dep
from services.api.routes import Served
from services.structure import export as ex
from services.structure import report
from services.structure.model_codec import Model

STEM = "robot"
XML = "application/xml"

files = APIRouter()  # mounted under /v1 and under /v1/mechanisms/{mechanism}


@dataclass(frozen=True)
class Built:
    version: str
    urdf: str
    meshes: dict[str, bytes]
    mjcf: str | None
    mjcf_error: ex.ExportError | None  # why there is no MJCF (MuJoCo missing, or refusing the model)


class Exports:
    """The last model's exports and report, each built on first request (one build at a time)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._built: Built | None = None
        self._report: tuple[str, str] | None = None  # version, page

    def get(self, model: Model) -> Built:
        with self._lock:
            if self._built is None or self._built.version != model.version:
                self._built = _build(model)
            return self._built

    def report(self, model: Model) -> str:
        with self._lock:
            if self._report is None or self._report[0] != model.version:
                self._report = (model.version, report.inline(report.build(model)))
            return self._report[1]


def _build(model: Model) -> Built:
    exported = ex.export(model)
    try:
        mjcf, why = ex.to_mjcf(exported), None
    except ex.ExportError as exc:
        mjcf, why = None, exc
    prefix = f"{STEM}_"
    return Built(model.version, ex.to_urdf(exported, prefix), ex.meshes(exported, prefix), mjcf, why)


def _exports(request: Request) -> Exports:
    """The exports of the request's mechanism (``request.app.state.exports``, by mechanism name)."""
    return request.app.state.exports[mechanism_dep(request).name]


async def _built(request: Request, model: Model) -> Built:
    try:
        return await run_in_threadpool(_exports(request).get, model)
    except ex.ExportError as exc:
        raise HTTPException(409, f"the model cannot be exported: {exc}") from exc


def _file(body: str | bytes, media_type: str, name: str, version: str) -> Response:
    headers = {"Content-Disposition": f'inline; filename="{name}"', "ETag": f'"{version}"'}
    return Response(body, media_type=media_type, headers=headers)


@files.get("/model/urdf")
async def urdf(request: Request, model: Served) -> Response:
    built = await _built(request, model)
    return _file(built.urdf, XML, f"{STEM}.urdf", built.version)


@files.get("/model/urdf.zip")
async def urdf_zip(request: Request, model: Served) -> Response:
    built = await _built(request, model)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(f"{STEM}.urdf", built.urdf)
        for name, data in built.meshes.items():
            z.writestr(name, data)
    return _file(buffer.getvalue(), "application/zip", f"{STEM}.zip", built.version)


@files.get("/model/mjcf")
async def mjcf(request: Request, model: Served) -> Response:
    built = await _built(request, model)
    if built.mjcf is None:
        status = 501 if isinstance(built.mjcf_error, ex.NotInstalled) else 409
        raise HTTPException(status, f"no MJCF: {built.mjcf_error}")
    return _file(built.mjcf, XML, f"{STEM}.xml", built.version)


@files.get("/model/report")
async def model_report(request: Request, model: Served) -> Response:
    page = await run_in_threadpool(_exports(request).report, model)
    return Response(page, media_type="text/html; charset=utf-8", headers={"ETag": f'"{model.version}"'})
