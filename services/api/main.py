"""Composition root of the api service: the gateway on ``API_HOST:API_PORT`` through uvicorn, the latest model
from ``obik/model`` (persisted under ``API_MODEL_DIR``), estimates published on ``obik/joints``: those of HTTP
image sets and (``API_LIVE``) those of the live simulator's frame sets; the model registry asked of the structure
service. Image sets are estimated here, or (``API_ESTIMATE_WORKERS=bus``) by the estimate workers on the bus
(:mod:`services.api.workers`). One process serves every mechanism of ``API_MECHANISMS``, each with its keys, its model store and its
learning runs (:mod:`services.api.mechanisms`).

HTTP comes up first, with the persisted model, and the bus joins when its router answers: a gateway restarted
while the router is down still serves the model it had."""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from functools import reduce
from typing import Any

import uvicorn
import zenoh

from services.api.app import create_app
from services.api.bus import GatewayBus, persisted
from services.api.estimates import Files, HereEstimates
from services.api.gateway import ModelHolder
from services.api.live import LiveFollower
from services.api.mechanisms import Mechanism
from services.api.registry import RegistryUnavailable
from services.api.settings import ApiSettings
from services.api.workers import WorkerPool
from services.estimation.image_sets import Prepared
from services.structure.store import ModelStore
from shared import topics
from shared.bus import BusSettings
from shared.messages import JointState, LearnRequest, ModelVersion, ModelVersions, RunStatus
from shared.runs import RunBook
from shared.service import Both, Closeable, Stop, configure_logging, read_settings, run_service

STARTUP_S = 10.0


class BusSlot:
    """The routes' view of the bus before and after it joins: nothing published, no runs and no registry until
    then."""

    def __init__(self, here: HereEstimates) -> None:
        self._bus: GatewayBus | None = None
        self.here = here  # image sets estimated in the gateway

    def attach(self, bus: GatewayBus) -> GatewayBus:
        self._bus = bus
        return bus

    def publish(self, state: JointState) -> None:
        if self._bus is not None:
            self._bus.publish(state)

    def learning(self) -> RunStatus | None:
        return self._bus.learning() if self._bus is not None else None

    def last_failure(self) -> RunStatus | None:
        return self._bus.last_failure() if self._bus is not None else None

    def start_run(self, request: LearnRequest) -> str | None:
        if self._bus is None:
            return "the gateway is not connected to the bus yet"
        return self._bus.start_run(request)

    def rejected(self) -> dict[str, int]:
        return self._bus.rejected() if self._bus is not None else {}

    def _joined(self) -> GatewayBus:
        if self._bus is None:
            raise RegistryUnavailable("the gateway is not connected to the bus yet")
        return self._bus

    def versions(self) -> ModelVersions:
        return self._joined().registry.versions()

    def doc(self, version: str) -> dict[str, Any]:
        return self._joined().registry.doc(version)

    def make_current(self, version: str) -> ModelVersion:
        return self._joined().registry.make_current(version)

    def estimate(
        self, served: Prepared, files: Files, stream: str | None, started: float, arrival: int
    ) -> tuple[JointState, str | None]:
        """The image set estimated by the bus's estimate workers (``API_ESTIMATE_WORKERS=bus``), or here before the
        gateway joins the bus."""
        workers = None if self._bus is None else self._bus.workers
        if workers is None:
            return self.here.estimate(served, files, stream, started, arrival)
        return workers.estimate(served, files, stream, started, arrival)


def _serve(server: uvicorn.Server) -> threading.Thread:
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + STARTUP_S
    while not server.started and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.05)
    return thread


@dataclass(frozen=True)
class Served:
    """One mechanism in the api process: its keys, its model (persisted in ``store``) and its bus, once joined."""

    name: str
    keys: topics.Keys
    holder: ModelHolder
    store: ModelStore
    slot: BusSlot

    @classmethod
    def load(cls, settings: ApiSettings, name: str) -> Served:
        holder, store = persisted(settings, name)
        here = HereEstimates(holder, settings.max_file_bytes)
        return cls(name, settings.keys(name), holder, store, BusSlot(here))

    def join(self, session: zenoh.Session, stop: Stop, settings: ApiSettings) -> Closeable:
        runs = RunBook(settings.run_timeouts_s)
        workers = None
        if settings.estimate_workers == "bus":
            timeouts = settings.worker_timeout_s, settings.stream_idle_s
            workers = WorkerPool(session, self.keys, *timeouts, self.slot.here.follow)
        timeout_s = settings.registry_timeout_s
        bus = GatewayBus(session, self.holder, self.store, stop, runs, timeout_s, self.keys, workers)
        self.slot.attach(bus)
        if not settings.live:
            return bus
        return Both(bus, LiveFollower(session, self.holder, bus.publish, stop, bus.rejections, self.keys))


def main() -> int:
    if (settings := read_settings("api", ApiSettings)) is None:
        return 2
    configure_logging(settings.log_level)
    served = [Served.load(settings, name) for name in settings.mechanisms]
    first, others = served[0], served[1:]
    remote = settings.estimate_workers == "bus"  # else image sets are estimated here
    mechanisms = [Mechanism(s.name, s.holder, s.slot, s.slot, s.keys, s.slot if remote else None) for s in others]
    app = create_app(settings, first.holder, first.slot, first.slot, mechanisms, first.slot if remote else None)
    server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning"))
    thread = _serve(server)
    if not server.started:
        print(f"api: cannot serve on {settings.host}:{settings.port} (is the port in use?)", file=sys.stderr)
        return 2

    def start(session: zenoh.Session, stop: Stop) -> Closeable:
        return reduce(Both, [s.join(session, stop, settings) for s in served])

    try:
        return run_service("api", BusSettings(), start)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
