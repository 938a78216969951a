"""The gateway on the bus: models arrive on ``obik/model`` (an advanced subscriber that also gets the latest one
when the gateway joins late), are persisted in the gateway's model directory (so a restart serves them even with
no bus) and swapped in; every estimate is published on ``obik/joints``. Samples are handled by a worker thread,
not in the Zenoh callback."""

from __future__ import annotations

import json
import logging
import os
import shutil
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import zenoh
import zenoh.ext

from services.api.gateway import ModelHolder, read_references
from services.structure.model import ModelError, load_model, model_from_files
from shared import codec, topics
from shared.messages import JointState, LearnRequest, ModelMessage, RunStatus
from shared.runs import request_run, run_finished
from shared.service import drain

log = logging.getLogger(__name__)


def persist(model_dir: Path, message: ModelMessage) -> dict[str, Any]:
    """Write a model message as a model directory (sidecar first, ``model.json`` replaced last); returns the
    ``model.json`` written."""
    model_dir.mkdir(parents=True, exist_ok=True)
    doc = dict(message.model)
    sidecar = str(doc.get("sidecar") or f"keypoints-{doc['version']}.npz")
    doc["sidecar"] = sidecar
    (model_dir / sidecar).write_bytes(message.sidecar)
    if message.reference:
        ref_dir = model_dir / f"reference-{doc['version']}"
        ref_dir.mkdir(exist_ok=True)
        for name, png in message.reference.items():
            (ref_dir / f"{Path(name).name}.png").write_bytes(png)
        doc["reference"] = ref_dir.name
    else:
        doc.pop("reference", None)
    tmp = model_dir / ".model.json.tmp"
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, model_dir / "model.json")
    for old in [*model_dir.glob("keypoints-*.npz"), *model_dir.glob("reference-*")]:
        if old.name not in (sidecar, doc.get("reference")):
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    return doc


def load_persisted(model_dir: Path, holder: ModelHolder) -> None:
    try:
        model = load_model(model_dir)
        holder.swap(model, read_references(model, model_dir))
        log.info("serving the persisted model from %s", model_dir)
    except ModelError as exc:
        log.info("no persisted model (%s)", exc)


class GatewayBus:
    def __init__(self, session: zenoh.Session, holder: ModelHolder, model_dir: Path) -> None:
        self.holder = holder
        self.model_dir = model_dir
        self._stop = threading.Event()
        self._models = zenoh.ext.declare_advanced_subscriber(
            session,
            topics.MODEL,
            zenoh.handlers.FifoChannel(4),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        )
        self._joints = session.declare_publisher(topics.JOINTS)
        self._session = session
        self._runs: dict[str, RunStatus] = {}  # the last status of each run, by run id
        self._runs_lock = threading.Lock()
        self._status = session.declare_subscriber(topics.RUN_STATUS_ALL, self._on_status)
        self._worker = threading.Thread(
            target=drain, args=(self._models, self._stop, self._on_model), name="gateway-models", daemon=True
        )
        self._worker.start()

    def _on_model(self, sample: zenoh.Sample) -> None:
        try:
            message = codec.decode(sample.payload.to_bytes(), ModelMessage)
            model = model_from_files(dict(message.model), message.sidecar)  # a bad model is never persisted
        except (codec.CodecError, ModelError) as exc:
            log.warning("ignoring a bad model message: %s", exc)
            return
        current = self.holder.get()
        if current is not None and current.version == model.version:
            return
        model = replace(model, doc=persist(self.model_dir, message))
        self.holder.swap(model, read_references(model, self.model_dir))
        log.info("now serving model %s", model.version)

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = codec.decode(sample.payload.to_bytes(), RunStatus)
        except codec.CodecError:
            return
        with self._runs_lock:
            self._runs[status.run_id] = status

    def learning(self) -> RunStatus | None:
        """The status of a run in progress, if any: started and not yet done by the structure service or failed."""
        with self._runs_lock:
            for status in self._runs.values():
                if not run_finished(status):
                    return status
        return None

    def last_failure(self) -> RunStatus | None:
        with self._runs_lock:
            failed = [s for s in self._runs.values() if s.state == "failed"]
        return failed[-1] if failed else None

    def start_run(self, request: LearnRequest) -> str | None:
        """Ask the simulator for a learning run; None when it accepted, else its reason."""
        if (why := request_run(self._session, request, timeout_s=5.0)) is not None:
            return why
        with self._runs_lock:
            self._runs[request.run_id] = RunStatus(
                run_id=request.run_id, service="api", state="running", stage="requested"
            )
        return None

    def publish(self, state: JointState) -> None:
        self._joints.put(codec.encode(state))

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=5)
        self._status.undeclare()
        self._models.undeclare()
        self._joints.undeclare()
