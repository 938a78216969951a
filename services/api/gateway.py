"""The gateway's state and inputs, no HTTP in it: the current model (swapped atomically; a request keeps the model
it started with) with where each stream's last image set left off, the 3D keypoints a client sends, and an uploaded
image set checked and handed to :mod:`services.estimation.image_sets`."""

from __future__ import annotations

import itertools
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from services.api.errors import GatewayError
from services.api.images import decode_pair, image_pairs
from services.estimation.image_sets import EstimationError, Last, Prepared, estimate_image_set
from services.structure.estimator import MAX_COORDINATE_M
from services.structure.model_codec import Model
from services.tracker.relocate import Sighting
from shared.messages import JointState

LIVE_STREAM = "sim-live"  # the stream the live simulator's frame sets are followed on (not a client's)
CAMERA_WORKERS = 4


class StreamsFull(GatewayError):
    """A new stream while as many as allowed are live."""


class ModelHolder:
    """The model served. A swap is atomic; a request keeps the snapshot it started with. It also remembers, per
    stream of image sets (each client's own, by name), where the last estimate of the model left off: where
    estimating the stream's next image set starts. A stream idle for ``stream_idle_s`` is forgotten; at most
    ``max_streams`` are kept. An image set of no stream is a cold start: nothing is remembered of it."""

    def __init__(self, model: Model | None = None, max_streams: int = 64, stream_idle_s: float = 300.0) -> None:
        self._pool = ThreadPoolExecutor(max_workers=CAMERA_WORKERS, thread_name_prefix="camera")
        self._served = None if model is None else Prepared.create(model, self._pool)
        self._last: dict[tuple[str, str], Last] = {}  # by (model version, stream)
        self._used: dict[str, float] = {}  # by stream: when it was last given an image set (time.monotonic)
        self._max_streams, self._idle_s = max_streams, stream_idle_s
        self._arrivals = itertools.count()
        self._lock = threading.Lock()
        self._swapped = threading.Condition(self._lock)

    def get(self) -> Model | None:
        with self._lock:
            return None if self._served is None else self._served.model

    def served(self) -> Prepared | None:
        with self._lock:
            return self._served

    def swap(self, model: Model) -> None:
        served = Prepared.create(model, self._pool)  # outside the lock: requests go on meanwhile
        with self._lock:
            self._served = served
            self._swapped.notify_all()

    def wait_serving(self, version: str, timeout_s: float) -> bool:
        """Whether model ``version`` is served within ``timeout_s`` (a swap may be on its way)."""
        with self._swapped:
            return self._swapped.wait_for(
                lambda: self._served is not None and self._served.model.version == version, timeout_s
            )

    def admit(self, stream: str, now: float | None = None) -> None:
        """Note an image set of ``stream``; forget the streams idle too long; raise :class:`StreamsFull` for a new
        stream while ``max_streams`` are live."""
        now = time.monotonic() if now is None else now
        with self._lock:
            for name in [n for n, t in self._used.items() if now - t > self._idle_s]:
                del self._used[name]
                self._last = {key: last for key, last in self._last.items() if key[1] != name}
            if stream not in self._used and len(self._used) >= self._max_streams:
                raise StreamsFull(
                    f"{len(self._used)} streams are live, the most this gateway keeps; one is forgotten after "
                    f"{self._idle_s:.0f} s without an image set"
                )
            self._used[stream] = now

    def forget(self, stream: str) -> None:
        """Forget where ``stream``'s last image set left off (its next starts afresh)."""
        with self._lock:
            self._last = {key: last for key, last in self._last.items() if key[1] != stream}

    def last(self, version: str, stream: str) -> Last | None:
        with self._lock:
            return self._last.get((version, stream))

    def arrival(self) -> int:
        """A number for an image set as it arrives, larger than any before: what :meth:`remember` orders by."""
        return next(self._arrivals)

    def remember(
        self,
        version: str,
        positions: np.ndarray,
        sightings: dict[str, Sighting] | None,
        arrival: int,
        stream: str,
    ) -> None:
        """Keep ``positions`` (joints it could not see keep their last value) and the cameras' ``sightings`` as
        the start of the next estimate of model ``version`` in ``stream``, unless an image set of the stream that
        arrived later than this one (``arrival``) was remembered already: with several estimates in flight, the
        next starts from the newest, not from whichever finished last. Other versions' states are dropped."""
        with self._lock:
            previous = self._last.get((version, stream))
            if previous is not None and arrival < previous.arrival:
                return
            if previous is not None and previous.positions is not None:
                positions = np.where(np.isfinite(positions), positions, previous.positions)
            seen = {**(previous.sightings if previous is not None else {}), **(sightings or {})}
            kept = {key: last for key, last in self._last.items() if key[0] == version}
            self._last = {
                **kept,
                (version, stream): Last(positions if np.isfinite(positions).all() else None, seen, arrival),
            }


@dataclass(frozen=True)
class KeypointObservation:
    """3D keypoints of the model's N keypoints: ``points`` (N, 3) world metres, ``seen`` (N,) bool."""

    points: np.ndarray
    seen: np.ndarray

    @classmethod
    def parse(cls, rows: list[list[float] | None], model: Model) -> KeypointObservation:
        n = len(model.kinematics.X)
        if len(rows) != n:
            raise GatewayError(f"expected {n} keypoints (the model's), got {len(rows)}")
        pts = np.full((n, 3), np.nan)
        for i, row in enumerate(rows):
            if row is None:
                continue
            if len(row) != 3:
                raise GatewayError(f"keypoint {i}: expected [x, y, z], got {len(row)} numbers")
            if not all(math.isfinite(v) for v in row):
                raise GatewayError(f"keypoint {i}: coordinates must be finite numbers")
            if max(abs(v) for v in row) > MAX_COORDINATE_M:
                raise GatewayError(f"keypoint {i}: {row} is over {MAX_COORDINATE_M:.0f} m from the world origin")
            pts[i] = row
        return cls(pts, np.isfinite(pts).all(1))


def estimate_images(
    prepared: Prepared,
    files: dict[str, tuple[bytes, str | None]],
    max_file_bytes: int,
    last: Last | None,
    started: float | None = None,
) -> tuple[JointState, dict[str, Sighting]]:
    """Joint values from one uploaded image set, ``files`` as for :func:`~services.api.images.image_pairs`: the
    files checked (cameras, sizes, types), then each camera's pair decoded in its task
    (:func:`~services.api.images.decode_pair`) and estimated (:func:`~services.estimation.image_sets.estimate_image_set`)."""
    pairs = image_pairs(files, prepared.cameras, max_file_bytes)
    try:
        return estimate_image_set(prepared, pairs, decode_pair, last, started)
    except EstimationError as exc:
        raise GatewayError(str(exc)) from exc
