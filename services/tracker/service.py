"""The tracker service's handlers: record a run's frame sets as they arrive (the dataset layout, in the work
directory), and when the run ends track it offline (forward and backward passes need the whole sequence), lift
and fuse, and publish the track set for the structure service.

Frames arrive on ``obik/sim/frames`` through a FIFO channel drained by a worker thread (callbacks must not
block); dropped frames simply leave the recording shorter. The run's reference frame is its last static frame
(the first frame, without a static segment), so that no lost frame can move the learned joints' zeros.
"""

from __future__ import annotations

import logging
import shutil
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from services.tracker.pipeline import TrackConfig, track_dataset
from services.tracker.settings import TrackerSettings
from shared import codec
from shared.dataset import Dataset, frame_name, write_depth, write_rgb
from shared.messages import CameraInfo, FrameSet, RunStatus, SimJoints, TrackSet, under
from shared.rig import Camera, save_rig
from shared.runs import StatusReporter
from shared.service import Rejections, Stop, guarded, spawn
from shared.tracks import depth_check_frames

log = logging.getLogger(__name__)
POLL_S = 0.02


@dataclass
class Recording:
    run_id: str
    root: Path
    cameras: list[CameraInfo]
    frames: int = 0
    static_frames: int = 0
    force: bool = False
    pending: list[Future[None]] = field(default_factory=list)
    truth: list[SimJoints | None] = field(default_factory=list)  # per recorded frame


def run_truth(frames: list[SimJoints | None], reference: int) -> SimJoints | None:
    """The simulator's joints over a run's recorded ``frames`` ((T, J) values; axes at the ``reference`` frame),
    or None unless every frame came with them, for the same joints."""
    known = [f for f in frames if f is not None]
    if not known or len(known) != len(frames) or any(f.names != known[0].names for f in known):
        return None
    values = np.stack([np.asarray(f.values, np.float64) for f in known])
    return SimJoints(known[0].names, known[0].types, values, known[reference].axes, known[reference].anchors)


def check_frame(frame: FrameSet, cameras: list[CameraInfo] | None) -> None:
    """Raise ValueError naming what is wrong with ``frame``: arrays that are not (C, H, W, 3) uint8 RGB and
    (C, H, W) uint16 depth for its C cameras and their sizes, cameras that differ from the run's (``cameras``,
    None for a run's first frame), or duplicate camera ids."""
    cams = frame.cameras
    ids = [c.id for c in cams]
    if not cams or len(set(ids)) != len(ids):
        raise ValueError(f"frame set {frame.seq} of run {frame.run_id}: cameras {ids} must be distinct and not none")
    if cameras is not None and cams != cameras:
        raise ValueError(f"frame set {frame.seq} of run {frame.run_id}: its cameras differ from the run's")
    shapes = {(c.height, c.width) for c in cams}
    if len(shapes) != 1:
        raise ValueError(f"frame set {frame.seq}: cameras of different sizes {sorted(shapes)} in one frame set")
    (h, w), n = shapes.pop(), len(cams)
    if frame.rgb.dtype != np.uint8 or frame.rgb.shape != (n, h, w, 3):
        raise ValueError(
            f"frame set {frame.seq}: rgb is {frame.rgb.dtype} {frame.rgb.shape}, expected uint8 {(n, h, w, 3)}"
        )
    if frame.depth_mm.dtype != np.uint16 or frame.depth_mm.shape != (n, h, w):
        raise ValueError(
            f"frame set {frame.seq}: depth_mm is {frame.depth_mm.dtype} {frame.depth_mm.shape}, expected uint16 {(n, h, w)}"
        )


class TrackerService:
    def __init__(self, session: zenoh.Session, settings: TrackerSettings, stop: Stop) -> None:
        self.settings = settings
        keys = settings.keys
        self.status = StatusReporter(session, "tracker", keys)
        self._stop = stop
        self._tracks = session.declare_publisher(
            keys.tracks, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
        )
        self._sub = session.declare_subscriber(keys.sim_frames, zenoh.handlers.FifoChannel(512))
        self._cancelled: set[str] = set()  # runs the simulator gave up on (stopped or failed): not tracked
        self.rejections = Rejections()
        self._sim_status = session.declare_subscriber(
            keys.run_status("sim"), guarded(self._on_sim_status, self.rejections)
        )
        self._writer = ThreadPoolExecutor(max_workers=2)
        self._worker = spawn("tracker-frames", self._drain, stop)

    def _on_sim_status(self, sample: zenoh.Sample) -> None:
        status = codec.decode(sample.payload.to_bytes(), RunStatus)
        if status.state == "failed":
            self._cancelled.add(status.run_id)

    def _drain(self) -> None:
        current: Recording | None = None
        idle = 0.0
        while not self._stop.is_set():
            sample = self._sub.try_recv()
            if current is not None and current.run_id in self._cancelled:
                self._discard(current)
                current = None
            if sample is None:
                self._stop.wait(POLL_S)
                idle += POLL_S
                if current is not None and idle > self.settings.idle_timeout_s:
                    self._finish(current, "(its last frames were lost)")
                    current = None
                continue
            idle = 0.0
            try:
                frame = codec.decode(sample.payload.to_bytes(), FrameSet)
                check_frame(frame, None if current is None or current.run_id != frame.run_id else current.cameras)
            except ValueError as exc:  # CodecError among them
                log.warning("skipped a frame set on %s: %s", sample.key_expr, exc)
                self.rejections.add(str(sample.key_expr))
                continue
            if frame.run_id in self._cancelled:
                continue
            if current is None or current.run_id != frame.run_id:
                if current is not None:
                    self._finish(current, "(cut short by a new run)")
                current = self._start(frame)
            self._record(current, frame)
            if frame.last:
                self._finish(current)
                current = None

    def _start(self, frame: FrameSet) -> Recording:
        self.settings.work_dir.mkdir(parents=True, exist_ok=True)
        root = under(self.settings.work_dir, frame.run_id)
        shutil.rmtree(root, ignore_errors=True)
        cams = [Camera.from_info(c) for c in frame.cameras]
        for c in cams:
            under(root, c.id, "rgb").mkdir(parents=True)
            under(root, c.id, "depth").mkdir(parents=True)
        save_rig(root / "rig.yaml", cams)
        self.status(frame.run_id, "running", "tracker", f"recording {frame.total} frames")
        return Recording(frame.run_id, root, list(frame.cameras), force=frame.force)

    def _record(self, rec: Recording, frame: FrameSet) -> None:
        name = frame_name(rec.frames)
        for i, cam in enumerate(rec.cameras):
            rec.pending.append(self._writer.submit(write_rgb, rec.root / cam.id / "rgb" / name, np.array(frame.rgb[i])))
            rec.pending.append(
                self._writer.submit(write_depth, rec.root / cam.id / "depth" / name, np.array(frame.depth_mm[i]))
            )
        rec.frames += 1
        rec.static_frames += frame.segment == "static"
        rec.truth.append(frame.truth)

    def _discard(self, rec: Recording) -> None:
        for f in rec.pending:
            f.exception()  # waits; a failed write matters no more
        shutil.rmtree(rec.root, ignore_errors=True)
        self.status(rec.run_id, "failed", "tracker", "the simulator gave up on the run: nothing tracked")

    def _finish(self, rec: Recording, note: str = "") -> None:
        try:
            for f in rec.pending:
                f.result()
            rec.pending.clear()
            if rec.frames <= rec.static_frames:
                raise ValueError(f"the run has {rec.frames} frames, {rec.static_frames} of them static: no motion")
            self.status(rec.run_id, "running", "tracker", f"tracking {rec.frames} frames {note}".strip())
            dataset = Dataset.open(rec.root)
            # The reference frame, where the joints' zero is, is the last static frame: the pose the motion starts
            # from. The first motion frame shows that pose too, but frames arrive with drop-on-congestion, and had
            # it been lost, the next one would have moved every zero by that frame's motion.
            k = max(rec.static_frames - 1, 0)
            config = TrackConfig(
                backend=self.settings.backend,
                points_per_camera=self.settings.points_per_camera,
                ref_frame=k,
                checkpoint=self.settings.checkpoint,
            )
            tracks = track_dataset(dataset, config)
            checked = depth_check_frames(rec.frames - k)
            msg = TrackSet(
                run_id=rec.run_id,
                static_frames=k,
                cameras=rec.cameras,
                points=tracks.points,
                visible=tracks.visible,
                camera=tracks.camera,
                descriptors=tracks.descriptors,
                uv=tracks.uv,
                reference_rgb=np.stack([dataset.rgb(c.id, k) for c in rec.cameras]),
                reference_depth_mm=dataset.depth_mm([k])[:, 0],
                force=rec.force,
                truth=run_truth(rec.truth, k),
                check_frames=[int(f) for f in checked],
                check_depth_mm=dataset.depth_mm([k + int(f) for f in checked]),
            )
            self._tracks.put(codec.encode(msg))
            self.status(rec.run_id, "done", "tracker", f"{tracks.count} tracks over {tracks.frames} frames")
        except Exception as exc:  # a failed run is reported; the service goes on
            log.exception("tracking run %s failed", rec.run_id)
            self.status(rec.run_id, "failed", "tracker", str(exc))

    def close(self) -> None:
        self._worker.join(timeout=30)
        self._writer.shutdown()
        self._sim_status.undeclare()
        self._sub.undeclare()
        self._tracks.undeclare()
        self.status.close()
