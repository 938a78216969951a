"""The gateway following the live simulator: every frame set on ``obik/sim/live`` is estimated with the model
served, the way an uploaded image set is (:func:`~services.estimation.image_sets.estimate_image_set`, the
gateway's stream ``sim-live`` in its :class:`~services.api.gateway.ModelHolder`), and its ``JointState``
published on ``obik/joints`` with the frame set's ``stamp`` and ``seq`` and the latency from that stamp.

Only the newest frame set waits (a slot of one): those that arrive while one is estimated replace each other,
so a slow estimator drops frames and never queues them. A frame set is estimated from the model's reference
frame alone (``anchored``) where :class:`~services.api.anchoring.Anchoring` says so: once the mechanism stands
still after a motion, and while a joint stays null, where the followed joint values lie within the model's
learned ranges. Where the anchored estimate leaves a joint null, the frame set is followed too and the estimate
that gives more joint values goes out.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import msgspec
import numpy as np
import zenoh

from services.api.anchoring import Anchoring
from services.api.gateway import LIVE_STREAM, ModelHolder
from services.estimation.image_sets import EstimationError, Last, Prepared, estimate_image_set
from services.tracker.queries import gray
from services.tracker.relocate import Sighting
from shared import codec, topics
from shared.messages import FrameSet, JointState
from shared.rig import Camera
from shared.service import Rejections, Stop, guarded, spawn

log = logging.getLogger(__name__)

WAKE_S = 0.5  # how often the worker looks at the stop flag while no frame set comes


def estimate_frame_set(
    prepared: Prepared, frames: FrameSet, last: Last | None, now: Callable[[], float] = time.time
) -> tuple[JointState, dict[str, Sighting]]:
    """Joint values from one frame set with ``prepared``'s model, followed from ``last`` (the stream's
    :class:`~services.estimation.image_sets.Last`, or None): the cameras the model has, each image turned grey.
    The answer carries the frame set's stamp and seq, and its latency counts from that stamp (``now``: the clock
    of the stamps). Raises :class:`EstimationError` for frame sets the model cannot estimate from."""
    index = {c.id: i for i, c in enumerate(frames.cameras) if c.id in prepared.cameras}
    if not index:
        raise EstimationError(
            f"the frame set's cameras {[c.id for c in frames.cameras]} are none of the model's {sorted(prepared.cameras)}"
        )
    n = len(frames.cameras)
    if frames.rgb.shape[:1] != (n,) or frames.rgb.ndim != 4 or frames.depth_mm.shape != frames.rgb.shape[:3]:
        raise EstimationError(f"frame set arrays rgb {frames.rgb.shape}, depth {frames.depth_mm.shape} for {n} cameras")

    def decode(camera: Camera, i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb, depth = frames.rgb[i], frames.depth_mm[i]
        if rgb.shape != (camera.height, camera.width, 3) or depth.dtype != np.uint16:
            raise EstimationError(
                f"camera {camera.id}: the frame set's image is {rgb.shape} {depth.dtype}; the model's camera is "
                f"{camera.width}x{camera.height} with uint16 depth"
            )
        return gray(rgb), depth

    state, sightings = estimate_image_set(prepared, index, decode, last)
    latency_ms = (now() - frames.stamp) * 1000
    out = msgspec.structs.replace(
        state, stamp=frames.stamp, seq=frames.seq, latency_ms=latency_ms, anchored=last is None
    )
    return out, sightings


def _in_range(prepared: Prepared, positions: np.ndarray | None) -> bool:
    """Whether joint values lie within the model's learned ranges (None: no values followed yet): a cold start's
    search covers them (widened a little), and beyond them is not relied on (the planar arm's demo goal lies 10-20
    deg beyond them, where its cold starts left a joint null), so there nothing is anchored."""
    if positions is None:
        return True
    lo, hi = np.array([j["range"] for j in prepared.model.doc["joints"]], float).reshape(-1, 2).T
    return bool(((lo <= positions) & (positions <= hi)).all())


def _given(state: JointState) -> int:
    """How many of an estimate's joint values are given (not null)."""
    return int(np.isfinite(np.array(state.position, float)).sum())


class LiveFollower:
    """Subscribes to ``obik/sim/live`` (``keys``' mechanism's; newest sample only) and estimates each frame set
    taken in a worker."""

    def __init__(
        self,
        session: zenoh.Session,
        holder: ModelHolder,
        publish: Callable[[JointState], None],
        stop: Stop,
        rejections: Rejections | None = None,
        keys: topics.Keys = topics.DEFAULT,
    ) -> None:
        self.holder = holder
        self._publish = publish
        self._stop = stop
        self._newest: zenoh.Sample | None = None  # a slot of one: a frame set arriving replaces the one waiting
        self._lock = threading.Lock()
        self._arrived = threading.Event()
        self._anchoring = Anchoring()  # the worker's alone
        self._frames = session.declare_subscriber(keys.sim_live, self._on_sample)
        self._take = guarded(self._estimate, rejections)
        self._worker = spawn("api-live", self._run, stop)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._newest = sample
        self._arrived.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._arrived.wait(WAKE_S):
                continue
            with self._lock:
                sample, self._newest = self._newest, None
                self._arrived.clear()
            if sample is not None:
                self._take(sample)

    def _estimate(self, sample: zenoh.Sample) -> None:
        frames = codec.decode(sample.payload.to_bytes(), FrameSet)
        served = self.holder.served()
        if served is None:
            return  # no model yet: nothing to estimate with
        version, arrival = served.model.version, self.holder.arrival()
        last = self.holder.last(version, LIVE_STREAM)
        anchor = last is None or (_in_range(served, last.positions) and self._anchoring.due(time.monotonic()))
        state, sightings = estimate_frame_set(served, frames, None if anchor else last)
        if last is not None and anchor and _given(state) < len(state.position):  # the cold start left a joint null
            followed = estimate_frame_set(served, frames, last)  # ... which the following may give (out of the
            if _given(followed[0]) > _given(state):  # learned range, where a cold start does not place it)
                state, sightings = followed
        positions = np.array(state.position, float)
        bodies = {cid: served.model.kinematics.body[sel] for cid, sel in served.keypoints.items()}
        before = {} if last is None else last.sightings
        self._anchoring = self._anchoring.after(anchor, before, sightings, bodies, positions, time.monotonic())
        self.holder.remember(version, positions, sightings, arrival, LIVE_STREAM)
        self._publish(state)

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=10)
        self._frames.undeclare()
