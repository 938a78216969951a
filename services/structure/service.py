"""The structure service's handlers: learn from each run's track set, keep the model on disk, publish it, and
answer the model registry (:mod:`services.structure.registry`: the kept versions, and a rollback to one of them).

A failed learning run is reported on ``obik/run/status/structure`` and leaves the last good model in place,
on disk and on the bus. So does a model worse than the current one (:func:`~services.structure.store.worse_than`):
it is kept as a version but made current only when the run asked for it (``TrackSet.force``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping

import numpy as np
import zenoh

from services.structure.depth_check import DepthViews, checked
from services.structure.evaluate import truth_arrays, truths_of_run
from services.structure.learn import LearnConfig, learn
from services.structure.model import build_model, figures_arrays
from services.structure.model_codec import Model, ModelError, model_message, worse_than
from services.structure.registry import RegistryAnswers
from services.structure.settings import StructureSettings
from services.structure.store import ModelStore
from shared import codec
from shared.messages import TrackSet
from shared.model_channel import ModelPublisher
from shared.rig import Camera
from shared.runs import StatusReporter
from shared.service import Rejections, Stop, drain, spawn
from shared.tracks import Tracks3D

log = logging.getLogger(__name__)


class StructureService:
    def __init__(self, session: zenoh.Session, settings: StructureSettings, stop: Stop) -> None:
        self.settings = settings
        keys = settings.keys
        self.status = StatusReporter(session, "structure", keys)
        self.models = ModelPublisher(session, keys)
        self.store = ModelStore(settings.model_dir, keep=settings.max_versions)
        self.rejections = Rejections()
        self.current: Model | None = None
        self._lock = threading.Lock()  # the current model: on disk, here and on the bus, changed as one
        self._report_lock = threading.Lock()
        self._reporter: threading.Thread | None = None
        self._sub = session.declare_subscriber(keys.tracks, zenoh.handlers.FifoChannel(8))
        try:
            self.current, why = self.store.load_any()
            if why is not None:
                log.warning(
                    "the current model cannot be read (%s); serving the kept version %s", why, self.current.version
                )
            self.models.publish(model_message(self.current))
            log.info("serving the model %s from %s", self.current.version, settings.model_dir)
        except ModelError as exc:
            log.info("no model yet (%s)", exc)
        self._worker = spawn("structure-tracks", lambda: drain(self._sub, stop, self._on_tracks, self.rejections), stop)
        self.registry = RegistryAnswers(
            session, self.store, self.make_current, self._report_later, stop, self.rejections, keys
        )

    def _on_tracks(self, sample: zenoh.Sample) -> None:
        self.learn(codec.decode(sample.payload.to_bytes(), TrackSet))

    def _report(self, model: Model, figures: Mapping[str, np.ndarray] | None = None) -> None:
        """The current model's report under the model directory (``figures``: its arrays, else those kept with
        it), unless another model was made current meanwhile; one report at a time. A report that cannot be drawn
        or written is logged and the learning run goes on."""
        from services.structure import report

        with self._report_lock:
            if self.current is None or self.current.version != model.version:
                return
            try:
                self.store.write_report(report.build(model, self.store.figures(model) if figures is None else figures))
            except Exception:
                log.exception("the report of model %s could not be written", model.version)

    def _report_later(self, model: Model) -> None:
        """The report of a model made current again, drawn off the registry's worker (it takes seconds)."""
        self._reporter = threading.Thread(target=self._report, args=(model,), name="structure-report", daemon=True)
        self._reporter.start()

    def learn(self, msg: TrackSet) -> Model | None:
        self.status(msg.run_id, "running", "structure", "learning")
        try:
            cameras = [Camera.from_info(c) for c in msg.cameras]
            tracks = Tracks3D.create(
                msg.points, msg.visible, msg.camera, msg.uv, msg.descriptors, tuple(c.id for c in cameras)
            )
            config = LearnConfig(clustering=self.settings.clustering, gamma=self.settings.gamma)
            learned = learn(tracks, config, cameras=cameras, static_frames=msg.static_frames)
            reference = {c.id: (msg.reference_rgb[i], msg.reference_depth_mm[i]) for i, c in enumerate(cameras)}
            motion = tracks.select_frames(range(msg.static_frames, tracks.frames))
            if msg.check_depth_mm is not None:
                views = DepthViews.from_mm(cameras, msg.reference_depth_mm, msg.check_frames, msg.check_depth_mm)
                learned = checked(learned, motion, views)
            model = build_model(learned, motion, cameras, reference)
            figures = figures_arrays(learned)
            if msg.truth is not None:
                t = msg.truth
                figures |= truth_arrays(truths_of_run(t.names, t.types, t.values, t.axes, t.anchors, msg.static_frames))
            with self._lock:
                why = None if self.current is None or msg.force else worse_than(model, self.current)
                model = self.store.save(model, figures, current=why is None)
                if why is None:
                    self.current = model
                    self.models.publish(model_message(model))
            if why is None:
                self._report(model, figures)
        except ValueError as exc:  # bad input: the reason is the message
            self.status(msg.run_id, "failed", "structure", str(exc))
            return None
        except Exception as exc:  # a fault of ours: the run fails with it, the last good model stays, the service lives
            log.exception("learning run %s failed", msg.run_id)
            self.status(msg.run_id, "failed", "structure", f"internal error: {type(exc).__name__}: {exc}")
            return None
        if why is not None:
            kept = f"model {model.version} is kept as a version, not made current: {why}"
            self.status(msg.run_id, "failed", "structure", f"{kept} (learn again with force to replace it)")
            return None
        joints = ", ".join(f"{j['name']} {j['type']}" for j in model.doc["joints"])
        self.status(
            msg.run_id, "done", "structure", f"model {model.version}: {len(model.doc['bodies'])} bodies; {joints}"
        )
        return model

    def make_current(self, version: str) -> Model:
        """Make kept ``version`` the current model again (a rollback), on disk and on the bus; raises
        :class:`~services.structure.store.UnknownVersion` or :class:`ModelError`."""
        with self._lock:
            model = self.store.promote(version)
            self.current = model
            self.models.publish(model_message(model))
        log.info("model %s made current again", model.version)
        return model

    def close(self) -> None:
        self.registry.close()
        if self._reporter is not None:
            self._reporter.join(timeout=60)
        self._worker.join(timeout=60)
        self._sub.undeclare()
        self.models.close()
        self.status.close()
