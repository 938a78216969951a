"""The structure service's handlers: learn from each run's track set, keep the model on disk, publish it.

A failed learning run is reported on ``obik/run/status/structure`` and leaves the last good model in place,
on disk and on the bus.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import zenoh

from services.structure.learn import LearnConfig, learn
from services.structure.model import (
    Model,
    ModelError,
    build_model,
    figures_arrays,
    load_model,
    save_model,
    sidecar_bytes,
)
from services.structure.settings import StructureSettings
from shared import codec, topics
from shared.messages import ModelMessage, TrackSet
from shared.models import ModelPublisher
from shared.rig import Camera
from shared.runs import StatusReporter
from shared.service import drain
from shared.tracks import Tracks3D

log = logging.getLogger(__name__)


def model_message(model: Model, model_dir: Path) -> ModelMessage:
    """The bus form of a saved model: model.json, its keypoints sidecar and its reference frame's PNGs."""
    reference = {}
    if "reference" in model.doc:
        for png in sorted((model_dir / model.doc["reference"]).glob("*.png")):
            reference[png.stem] = png.read_bytes()
    return ModelMessage(model=model.doc, sidecar=sidecar_bytes(model_dir, model), reference=reference)


class StructureService:
    def __init__(self, session: zenoh.Session, settings: StructureSettings, stop: threading.Event) -> None:
        self.settings = settings
        self.status = StatusReporter(session, "structure")
        self.models = ModelPublisher(session)
        self._sub = session.declare_subscriber(topics.TRACKS, zenoh.handlers.FifoChannel(8))
        try:
            model = load_model(settings.model_dir)
            self.models.publish(model_message(model, settings.model_dir))
            log.info("serving the model %s from %s", model.version, settings.model_dir)
        except ModelError as exc:
            log.info("no model yet (%s)", exc)
        self._worker = threading.Thread(
            target=drain, args=(self._sub, stop, self._on_tracks), name="structure-tracks", daemon=True
        )
        self._worker.start()

    def _on_tracks(self, sample: zenoh.Sample) -> None:
        try:
            self.learn(codec.decode(sample.payload.to_bytes(), TrackSet))
        except codec.CodecError as exc:
            log.warning("dropping a bad track set: %s", exc)

    def learn(self, msg: TrackSet) -> Model | None:
        self.status(msg.run_id, "running", "structure", "learning")
        try:
            cameras = [Camera.from_info(c) for c in msg.cameras]
            tracks = Tracks3D.create(
                msg.points, msg.visible, msg.camera, msg.uv, msg.descriptors, tuple(c.id for c in cameras)
            )
            config = LearnConfig(clustering=self.settings.clustering, gamma=self.settings.gamma)
            learned = learn(tracks, config, cameras=cameras, static_frames=msg.static_frames)
            model = build_model(learned, tracks.select_frames(range(msg.static_frames, tracks.frames)), cameras)
            reference = {c.id: (msg.reference_rgb[i], msg.reference_depth_mm[i]) for i, c in enumerate(cameras)}
            model = save_model(self.settings.model_dir, model, reference, figures_arrays(learned))
            self.models.publish(model_message(model, self.settings.model_dir))
        except ValueError as exc:  # bad input: the reason is the message
            self.status(msg.run_id, "failed", "structure", str(exc))
            return None
        except Exception as exc:  # a fault of ours: the run fails with it, the last good model stays, the service lives
            log.exception("learning run %s failed", msg.run_id)
            self.status(msg.run_id, "failed", "structure", f"internal error: {type(exc).__name__}: {exc}")
            return None
        joints = ", ".join(f"{j['name']} {j['type']}" for j in model.doc["joints"])
        self.status(
            msg.run_id, "done", "structure", f"model {model.version}: {len(model.doc['bodies'])} bodies; {joints}"
        )
        return model

    def close(self) -> None:
        self._worker.join(timeout=60)
        self._sub.undeclare()
        self.models.close()
        self.status.close()
