"""The sim service's handlers: a queryable that starts and stops learning runs, a queryable for the rig, and
the worker that renders (or replays a recorded dataset) and publishes frame sets.

Frames go out on ``obik/sim/frames`` with drop-on-congestion (a slow consumer loses frames, it never stalls the
simulator); each carries its sequence number, so consumers see gaps. Rendering happens in the worker thread,
which owns the GL context.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from services.sim.notes import notes
from services.sim.settings import SimSettings
from services.sim.simulator import SimConfig, Simulation
from shared import codec
from shared.dataset import Dataset, depth_to_mm
from shared.messages import CameraInfo, FrameSet, InvalidName, LearnRequest, SimJoints, under
from shared.rig import rig_message
from shared.runs import StatusReporter
from shared.service import Rejections, guarded

log = logging.getLogger(__name__)


class SimService:
    def __init__(self, session: zenoh.Session, settings: SimSettings) -> None:
        self.settings = settings
        keys = settings.keys
        self.status = StatusReporter(session, "sim", keys)
        self._frames = session.declare_publisher(keys.sim_frames, congestion_control=zenoh.CongestionControl.DROP)
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._stop_run = threading.Event()
        self._rig: bytes | None = None
        self.rejections = Rejections()
        self._queryables = [
            session.declare_queryable(keys.sim_control, guarded(self._on_control, self.rejections)),
            session.declare_queryable(keys.sim_rig, guarded(self._on_rig, self.rejections)),
        ]

    def config(self, request: LearnRequest) -> SimConfig:
        return self.settings.sim_config(trajectory=request.trajectory, frames=request.frames, seed=request.seed)

    def _on_control(self, query: zenoh.Query) -> None:
        try:
            request = codec.decode(query.payload.to_bytes() if query.payload else b"", LearnRequest)
            if request.dataset is not None:
                self.dataset_path(request.dataset)
        except ValueError as exc:  # CodecError and InvalidName among them
            query.reply_err(str(exc))
            return
        with self._lock:
            busy = self._worker is not None and self._worker.is_alive()
            if request.action == "stop":
                self._stop_run.set()
                query.reply(query.key_expr, b'{"stopping": %s}' % (b"true" if busy else b"false"))
                return
            if busy:
                query.reply_err("a run is already in progress")
                return
            self._stop_run.clear()
            self._worker = threading.Thread(
                target=self._run, args=(request,), name=f"sim-run-{request.run_id}", daemon=True
            )
            self._worker.start()
        query.reply(query.key_expr, codec.encode(request))

    def dataset_path(self, name: str) -> Path:
        """The recorded dataset ``name`` (a path relative to the dataset root, of valid names), checked to lie
        under the root; raises :class:`~shared.messages.InvalidName`."""
        parts = Path(name).parts
        if not parts or Path(name).is_absolute():
            raise InvalidName(f"dataset {name!r} must be a path relative to the simulator's dataset root")
        return under(self.settings.dataset_root, *parts)

    def _on_rig(self, query: zenoh.Query) -> None:
        if self._rig is None:
            query.reply_err("no rig yet: the simulator has not prepared a run")
        else:
            query.reply(query.key_expr, self._rig)

    def _publish(
        self,
        request: LearnRequest,
        cameras: list[CameraInfo],
        seq: int,
        total: int,
        static: bool,
        rgb: np.ndarray,
        depth_mm: np.ndarray,
        truth: SimJoints | None = None,
    ) -> None:
        msg = FrameSet(
            run_id=request.run_id,
            seq=seq,
            total=total,
            stamp=seq / self.settings.fps,
            segment="static" if static else "motion",
            last=seq == total - 1,
            cameras=cameras,
            rgb=rgb,
            depth_mm=depth_mm,
            force=request.force,
            truth=truth,
        )
        self._frames.put(codec.encode(msg))

    def _run(self, request: LearnRequest) -> None:
        try:
            if request.dataset:
                self._replay(request, self.dataset_path(request.dataset))
            else:
                self._simulate(request)
        except Exception as exc:  # the run fails, the service lives on and says why
            log.exception("run %s failed", request.run_id)
            self.status(request.run_id, "failed", "sim", str(exc))

    def _simulate(self, request: LearnRequest) -> None:
        self.status(request.run_id, "running", "sim", "preparing the scene")
        sim = Simulation.prepare(self.config(request))
        for note in notes(sim):  # what ``obik sim record`` would print: small, far or unseen links, weak joints
            self.status(request.run_id, "running", "sim", note)
        cameras = [c.to_info() for c in sim.cameras]
        self._rig = codec.encode(rig_message(sim.cameras))
        qpos = np.concatenate([np.repeat(sim.qpos[:1], request.static_frames, 0), sim.qpos])
        total = len(qpos)
        self.status(request.run_id, "running", "sim", f"rendering {total} frames")
        names, types = [j.name for j in sim.scene.joints], [j.type for j in sim.scene.joints]
        for frame in sim.frames(qpos):
            if self._stop_run.is_set():
                self.status(request.run_id, "failed", "sim", "stopped on request")
                return
            axes, anchors = sim.scene.joint_axes_world()  # the scene stands at the frame's joint values
            truth = SimJoints(names, types, qpos[frame.index].astype(np.float64), axes, anchors)
            static = frame.index < request.static_frames
            self._publish(request, cameras, frame.index, total, static, frame.rgb, frame.depth_mm, truth)
        self.status(request.run_id, "done", "sim", f"published {total} frames")

    def _replay(self, request: LearnRequest, root: Path) -> None:
        dataset = Dataset.open(root)
        cameras = [c.to_info() for c in dataset.cameras]
        self._rig = codec.encode(rig_message(list(dataset.cameras)))
        total = dataset.frames
        self.status(request.run_id, "running", "sim", f"replaying {total} frames of {root}")
        for k in range(total):
            if self._stop_run.is_set():
                self.status(request.run_id, "failed", "sim", "stopped on request")
                return
            rgb = np.stack([dataset.rgb(c.id, k) for c in dataset.cameras])
            depth = np.stack([depth_to_mm(np.nan_to_num(dataset.depth(c.id, k))) for c in dataset.cameras])
            self._publish(request, cameras, k, total, k < request.static_frames, rgb, depth)
            time.sleep(0.001)  # let the consumer keep up; frames are dropped, never queued
        self.status(request.run_id, "done", "sim", f"replayed {total} frames")

    def close(self) -> None:
        self._stop_run.set()
        if self._worker is not None:
            self._worker.join(timeout=10)
        for q in self._queryables:
            q.undeclare()
        self._frames.undeclare()
        self.status.close()
