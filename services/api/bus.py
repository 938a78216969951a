"""The gateway on the bus: models arrive on ``obik/model`` (an advanced subscriber that also gets the latest one
when the gateway joins late), are persisted in the gateway's model directory (so a restart serves them even with
no bus) and swapped in; every estimate is published on ``obik/joints``. Samples are handled by a worker thread,
not in the Zenoh callback."""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

import zenoh
import zenoh.ext

from services.api.gateway import ModelHolder
from services.structure.model import ModelError, load_model, model_from_files
from shared import codec, topics
from shared.messages import JointState, ModelMessage

log = logging.getLogger(__name__)


def persist(model_dir: Path, message: ModelMessage) -> None:
    """Write a model message as a model directory (sidecar first, ``model.json`` replaced last)."""
    model_dir.mkdir(parents=True, exist_ok=True)
    doc = dict(message.model)
    sidecar = str(doc.get("sidecar") or f"keypoints-{doc['version']}.npz")
    doc["sidecar"] = sidecar
    (model_dir / sidecar).write_bytes(message.sidecar)
    tmp = model_dir / ".model.json.tmp"
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, model_dir / "model.json")
    for old in model_dir.glob("keypoints-*.npz"):
        if old.name != sidecar:
            old.unlink()


def load_persisted(model_dir: Path, holder: ModelHolder) -> None:
    try:
        holder.swap(load_model(model_dir))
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
        self._worker = threading.Thread(target=self._drain, name="gateway-models", daemon=True)
        self._worker.start()

    def _drain(self) -> None:
        while not self._stop.is_set():
            sample = self._models.try_recv()
            if sample is None:
                self._stop.wait(0.05)
                continue
            try:
                message = codec.decode(sample.payload.to_bytes(), ModelMessage)
                model = model_from_files(dict(message.model), message.sidecar)
            except (codec.CodecError, ModelError) as exc:
                log.warning("ignoring a bad model message: %s", exc)
                continue
            current = self.holder.get()
            if current is not None and current.version == model.version:
                continue
            persist(self.model_dir, message)
            self.holder.swap(model)
            log.info("now serving model %s", model.version)

    def publish(self, state: JointState) -> None:
        self._joints.put(codec.encode(state))

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=5)
        self._models.undeclare()
        self._joints.undeclare()
