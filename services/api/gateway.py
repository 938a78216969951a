"""The gateway's core, no HTTP in it: the current model (swapped atomically; a request keeps the model it
started with) and joint estimates from 3D keypoints of the model's keypoints."""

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
from services.structure.estimator import MAX_COORDINATE_M, Estimate, estimate, spread
from services.structure.model_codec import Model
from services.tracker.klt import SPARSE, KltTracker
from services.tracker.lift import LiftConfig, sample_depth
from services.tracker.relocate import Reference, Relocator, Sighting
from shared.dataset import depth_from_mm
from shared.geometry import pixel_to_world, world_to_pixel
from shared.messages import JointState
from shared.rig import Camera, cameras_from_dicts

CAMERA_WORKERS = 4
BASE_KEYPOINTS = 30  # per camera
BODY_KEYPOINTS = 40  # per camera and moving body


@dataclass(frozen=True)
class Served:
    """A model with what estimating from images needs: each camera's reference frame, prepared for relocating
    the camera's model keypoints, by camera id."""

    model: Model
    cameras: dict[str, Camera]  # by id
    keypoints: dict[str, np.ndarray]  # per camera, the model keypoints its image estimates use
    references: dict[str, Reference]
    tracker: Relocator
    pool: ThreadPoolExecutor  # the cameras of one image set are worked on in parallel (OpenCV releases the GIL)

    @classmethod
    def create(cls, model: Model, pool: ThreadPoolExecutor) -> Served:
        """Each camera's keypoints are found in image sets from the model's reference frame. Image estimates use up to
        ``BODY_KEYPOINTS`` of each camera's keypoints on each body the joints move (more add little to a body's
        pose and cost search time), and up to ``BASE_KEYPOINTS`` on the base (its pose is fixed; they tell that
        it is seen) but none on bodies no joint reaches: they cannot inform a joint value."""
        k = model.kinematics
        tracker = Relocator(KltTracker(SPARSE))
        keypoints, refs = {}, {}
        for i, cid in enumerate(model.camera_ids):
            mine = model.camera == i
            bodies = [spread(np.flatnonzero(mine & (k.body == b)), BODY_KEYPOINTS) for b in k.children]
            base = spread(np.flatnonzero(mine & (k.body == k.base)), BASE_KEYPOINTS)
            keypoints[cid] = sel = np.sort(np.concatenate([*bodies, base]))
            image = model.reference_rgb(cid) if len(sel) else None
            if image is not None:
                refs[cid] = tracker.reference(image, model.uv[sel])
        cameras = {c.id: c for c in cameras_from_dicts(model.doc["cameras"])} if model.doc["cameras"] else {}
        return cls(model, cameras, keypoints, refs, tracker, pool)


class ModelHolder:
    """The model served. A swap is atomic; a request keeps the snapshot it started with. It also remembers the
    last estimate of each model, where estimating the next image set starts."""

    def __init__(self, model: Model | None = None) -> None:
        self._pool = ThreadPoolExecutor(max_workers=CAMERA_WORKERS, thread_name_prefix="camera")
        self._served = None if model is None else Served.create(model, self._pool)
        self._last: dict[str, Last] = {}
        self._arrivals = itertools.count()
        self._lock = threading.Lock()

    def get(self) -> Model | None:
        with self._lock:
            return None if self._served is None else self._served.model

    def served(self) -> Served | None:
        with self._lock:
            return self._served

    def swap(self, model: Model) -> None:
        served = Served.create(model, self._pool)  # outside the lock: requests go on meanwhile
        with self._lock:
            self._served = served

    def last(self, version: str) -> Last | None:
        with self._lock:
            return self._last.get(version)

    def arrival(self) -> int:
        """A number for an image set as it arrives, larger than any before: what :meth:`remember` orders by."""
        return next(self._arrivals)

    def remember(
        self, version: str, positions: np.ndarray, sightings: dict[str, Sighting] | None, arrival: int
    ) -> None:
        """Keep ``positions`` (joints it could not see keep their last value) and the cameras' ``sightings`` as
        the start of the next estimate of model ``version``, unless an image set that arrived later than this
        one (``arrival``) was remembered already: with several estimates in flight, the next starts from the
        newest, not from whichever finished last."""
        with self._lock:
            previous = self._last.get(version)
            if previous is not None and arrival < previous.arrival:
                return
            if previous is not None and previous.positions is not None:
                positions = np.where(np.isfinite(positions), positions, previous.positions)
            seen = {**(previous.sightings if previous is not None else {}), **(sightings or {})}
            self._last = {version: Last(positions if np.isfinite(positions).all() else None, seen, arrival)}


@dataclass(frozen=True)
class Last:
    """Where the last estimate of a model left off: its joint values (None until all were seen) and where each
    camera last saw the model's keypoints. The gateway follows one stream of image sets."""

    positions: np.ndarray | None
    sightings: dict[str, Sighting]
    arrival: int  # of the image set they came from (:meth:`ModelHolder.arrival`)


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


def joint_state(model: Model, est: Estimate, started: float) -> JointState:
    """The JointState answer of an estimate that began at ``started`` (``time.perf_counter()``)."""
    return JointState(
        model_version=model.version,
        name=model.joint_names,
        position=[float(v) for v in est.positions],
        type=model.joint_types,
        residual_mm=est.residual_mm,
        latency_ms=(time.perf_counter() - started) * 1000,
        bodies_seen=est.bodies_seen,
        bodies_missing=est.bodies_missing,
    )


def estimate_keypoints(model: Model, obs: KeypointObservation) -> JointState:
    t = time.perf_counter()
    est = estimate(model.kinematics, obs.points, obs.seen)
    return joint_state(model, est, t)


def _guess(model: Model, camera: Camera, sel: np.ndarray, q0: np.ndarray | None) -> np.ndarray:
    """Where the model puts its keypoints ``sel`` in ``camera`` at joint values ``q0`` (reference pixels without)."""
    uv = model.uv[sel].astype(np.float64)
    if q0 is None:
        return uv
    k = model.kinematics
    poses = k.poses(q0)
    bodies, at = np.unique(k.body[sel], return_inverse=True)
    R = np.stack([poses[b][0] for b in bodies])[at]
    t = np.stack([poses[b][1] for b in bodies])[at]
    proj, _ = world_to_pixel(camera.K, camera.T_world_cam, np.einsum("nij,nj->ni", R, k.X[sel]) + t)
    return np.where(np.isfinite(proj), proj, uv)


def _camera_points(
    served: Served,
    camera: Camera,
    sel: np.ndarray,
    image: np.ndarray,
    depth_mm: np.ndarray,
    last: Last | None,
) -> tuple[np.ndarray, Sighting]:
    """World points (len(sel), 3) of the model keypoints ``sel`` seen by ``camera`` in one image pair (NaN where
    not found or without valid depth), and where they were found."""
    q0 = None if last is None else last.positions
    guess = _guess(served.model, camera, sel, q0)
    seen = served.tracker.relocate(
        served.references[camera.id], image, guess, None if last is None else last.sightings.get(camera.id)
    )
    depth = depth_from_mm(depth_mm)
    d = sample_depth(depth, seen.uv, LiftConfig())
    ok = seen.visible & np.isfinite(d)
    points = np.full((len(sel), 3), np.nan)
    points[ok] = pixel_to_world(camera.K, camera.T_world_cam, seen.uv[ok], d[ok])
    return points, seen


def estimate_image_set(
    served: Served,
    files: dict[str, tuple[bytes, str | None]],
    max_file_bytes: int,
    last: Last | None,
    started: float | None = None,
) -> tuple[JointState, dict[str, Sighting]]:
    """Joint values from one image set, ``files`` as for :func:`~services.api.images.image_pairs`. Each camera's pair is decoded,
    checked, and its model keypoints followed from where the ``last`` image set showed them, or found from the
    model's reference frame starting where the model puts them at the last estimate, then lifted with the depth:
    one task per camera, in parallel. The joints are estimated from all cameras together. Also returns this set's
    sightings, the start of the next. The latency counts from ``started`` (``time.perf_counter()``; default: now)."""
    t = time.perf_counter() if started is None else started
    pairs = image_pairs(files, served.cameras, max_file_bytes)
    model = served.model
    for cid in pairs:
        if len(served.keypoints[cid]) and cid not in served.references:
            raise GatewayError(f"the model has no reference image of camera {cid!r}: it cannot estimate from images")

    def camera(cid: str) -> tuple[np.ndarray, Sighting] | None:
        image, depth = decode_pair(served.cameras[cid], pairs[cid])
        sel = served.keypoints[cid]
        if len(sel) == 0:
            return None  # the camera sees none of the keypoints that tell joint values
        return _camera_points(served, served.cameras[cid], sel, image, depth, last)

    points = np.full((len(model.kinematics.X), 3), np.nan)
    sightings = {}
    for cid, found in zip(pairs, served.pool.map(camera, pairs), strict=True):
        if found is not None:
            points[served.keypoints[cid]], sightings[cid] = found
    est = estimate(model.kinematics, points, np.isfinite(points).all(1), None if last is None else last.positions)
    return joint_state(model, est, t), sightings
