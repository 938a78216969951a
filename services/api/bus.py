"""The gateway on the bus: models arrive on ``obik/model`` (:class:`ModelFeed`: an advanced subscriber that also
gets the latest one when the gateway joins late), are validated completely, persisted in the gateway's model store
(so a restart serves them even with no bus) and swapped in; image sets go to the estimate workers where it has
them (``workers``, a :class:`~services.api.workers.WorkerPool`); every estimate is published on ``obik/joints``; learning runs are started on
``obik/sim/control`` and followed on ``obik/run/status/**`` (:class:`~shared.runs.RunBook`, with the services'
presence on ``obik/service/**``); the model registry is asked of the structure service (``registry``, a
:class:`~services.api.registry.BusRegistry`). One per mechanism: a named mechanism's keys are under
``obik/<mechanism>/`` (``keys``, :class:`~shared.topics.Keys`). Model samples are handled by a worker thread,
not in the Zenoh callback; every handler is guarded (a bad sample is logged, counted and skipped)."""

from __future__ import annotations

import logging
import threading
import time

import zenoh
import zenoh.ext

from services.api.gateway import ModelHolder
from services.api.registry import BusRegistry
from services.api.settings import ApiSettings
from services.api.workers import WorkerPool
from services.structure.model_codec import Model, ModelError, from_message
from services.structure.store import ModelStore
from shared import codec, topics
from shared.messages import JointState, LearnRequest, ModelMessage, RunStatus
from shared.runs import RunBook, request_run
from shared.service import Rejections, Stop, drain, guarded, spawn

log = logging.getLogger(__name__)


def load_persisted(store: ModelStore, holder: ModelHolder) -> None:
    """Serve the store's current model (or its newest readable version) if it has one."""
    try:
        model, why = store.load_any()
    except ModelError as exc:
        log.info("no persisted model (%s)", exc)
        return
    if why is not None:
        log.warning("the current model cannot be read (%s); serving the kept version %s", why, model.version)
    holder.swap(model)
    log.info("serving the persisted model %s from %s", model.version, store.root)


def persisted(settings: ApiSettings, mechanism: str) -> tuple[ModelHolder, ModelStore]:
    """``mechanism``'s model holder (streams bounded by the settings) and its model store, serving the store's
    model if it has one: how the api and the estimate workers start."""
    holder = ModelHolder(max_streams=settings.max_streams, stream_idle_s=settings.stream_idle_s)
    store = ModelStore(settings.mechanism_dir(mechanism), keep=settings.max_versions)
    load_persisted(store, holder)
    return holder, store


class ModelFeed:
    """Models of ``keys``' mechanism from ``obik/model`` (an advanced subscriber: the latest one too when joining
    late), each validated completely, made current in ``store`` and swapped into ``holder`` by a worker thread."""

    def __init__(
        self,
        session: zenoh.Session,
        holder: ModelHolder,
        store: ModelStore,
        stop: Stop,
        rejections: Rejections,
        keys: topics.Keys = topics.DEFAULT,
    ) -> None:
        self.holder, self.store = holder, store
        self._stop = stop
        self._models = zenoh.ext.declare_advanced_subscriber(
            session,
            keys.model,
            zenoh.handlers.FifoChannel(4),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        )
        self._worker = spawn("gateway-models", lambda: drain(self._models, stop, self._on_model, rejections), stop)

    def _on_model(self, sample: zenoh.Sample) -> None:
        model = from_message(codec.decode(sample.payload.to_bytes(), ModelMessage))  # validated before any write
        current = self.holder.get()
        if current is not None and current.version == model.version:
            return
        self.holder.swap(self._persist(model))
        log.info("now serving model %s", model.version)

    def _persist(self, model: Model) -> Model:
        """``model`` made current in the store: a version kept there already (a rollback) is switched to, not
        written again, so the store's order of versions stays the order they were learned in."""
        if model.version in self.store.versions():
            try:
                return self.store.promote(model.version)
            except ModelError as exc:
                log.warning("the kept copy of model %s cannot be read (%s); writing it again", model.version, exc)
        return self.store.save(model)

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=5)
        self._models.undeclare()


class GatewayBus:
    def __init__(
        self,
        session: zenoh.Session,
        holder: ModelHolder,
        store: ModelStore,
        stop: Stop,
        runs: RunBook,
        registry_timeout_s: float = 5.0,
        keys: topics.Keys = topics.DEFAULT,
        workers: WorkerPool | None = None,
    ) -> None:
        self.holder = holder
        self.store = store
        self.runs = runs
        self.keys = keys
        self.workers = workers  # the estimate workers image sets go to, None where they are estimated here
        self.registry = BusRegistry(session, registry_timeout_s, keys)
        self.rejections = Rejections()
        self._stop = stop
        self._session = session
        self._models = ModelFeed(session, holder, store, stop, self.rejections, keys)
        self._joints = session.declare_publisher(keys.joints)
        self._presence = session.liveliness().declare_subscriber(
            keys.services_all, guarded(self._on_presence, self.rejections), history=True
        )
        self._status = session.declare_subscriber(keys.run_status_all, guarded(self._on_status, self.rejections))

    def _on_presence(self, sample: zenoh.Sample) -> None:
        name = self.keys.service_name(str(sample.key_expr))
        if sample.kind == zenoh.SampleKind.DELETE:
            self._stop_runs(self.runs.service_gone(name, time.monotonic()))
        else:
            self.runs.service_up(name)

    def _stop_runs(self, run_ids: list[str]) -> None:
        """Ask the simulator to stop runs that failed here (it may still be rendering them), off the caller's
        thread: a Zenoh callback must not block on a query."""
        for run_id in run_ids:
            stop = LearnRequest(run_id=run_id, action="stop")
            args = (self._session, stop, 10.0, self.keys)
            threading.Thread(target=request_run, args=args, name=f"stop-{run_id}", daemon=True).start()

    def _on_status(self, sample: zenoh.Sample) -> None:
        status = codec.decode(sample.payload.to_bytes(), RunStatus)
        key = str(sample.key_expr)
        if key != self.keys.run_status(status.service):
            raise ValueError(f"a status of the {status.service} service on {key}")
        if (why := self.runs.take(status, time.monotonic())) is not None:
            raise ValueError(f"status of run {status.run_id} refused: {why}")

    def learning(self) -> RunStatus | None:
        """The status of a run in progress, if any: started and not yet finished, failed or timed out."""
        now = time.monotonic()
        self._stop_runs(self.runs.expire(now))
        return self.runs.learning()

    def last_failure(self) -> RunStatus | None:
        return self.runs.last_failure()

    def rejected(self) -> dict[str, int]:
        """Bus samples refused so far, by key."""
        return self.rejections.counts()

    def start_run(self, request: LearnRequest) -> str | None:
        """Ask the simulator for a learning run; None when it accepted, else its reason."""
        if (why := request_run(self._session, request, 5.0, self.keys)) is not None:
            return why
        self.runs.requested(request.run_id, time.monotonic())
        return None

    def publish(self, state: JointState) -> None:
        self._joints.put(codec.encode(state))

    def close(self) -> None:
        self._models.close()
        if self.workers is not None:
            self.workers.close()
        self._status.undeclare()
        self._presence.undeclare()
        self._joints.undeclare()
