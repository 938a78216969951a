"""Joint values from images, with a learned model: following the model's keypoints through a stream of image sets
(:class:`Prepared`, :class:`Last`, :func:`estimate_image_set`: the gateway's, one set at a time), and 3D keypoints
to a ``JointState`` (:func:`estimate_keypoints`). No HTTP here: the gateway decodes and checks what clients send.

Pixels are OpenCV's (x right, y down), depth in millimetres (0 invalid), points in world metres; joint values in
radians or metres relative to the model's reference frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np

from services.estimation.predict import guess, predicted_warps, surface_normals
from services.estimation.search import SEARCH_MIN_FOUND, View, place_unseen, unsupported
from services.structure.estimator import Estimate, estimate, spread
from services.structure.model_codec import Model
from services.tracker.klt import SPARSE, KltTracker
from services.tracker.lift import LiftConfig, query_mask, sample_depth
from services.tracker.relocate import Reference, Relocator, Sighting, for_matching
from shared.dataset import depth_from_mm
from shared.geometry import pixel_to_world
from shared.messages import JointState
from shared.rig import Camera, cameras_from_dicts

BASE_KEYPOINTS = 30  # per camera
BODY_KEYPOINTS = 40  # per camera and moving body
JUMP_KEYPOINTS = SEARCH_MIN_FOUND  # a body seen with as many keypoints as place it ...
JUMP_SHARE = 0.25  # ... and then with under this share of them has jumped
SECOND_LOOK_PX = 8.0  # a lost keypoint the first estimate moves this far (pixels) is searched for once more
P = TypeVar("P")


class EstimationError(ValueError):
    """An image set the model cannot estimate from; the message names the problem."""


@dataclass(frozen=True)
class Prepared:
    """A model with what estimating from images needs: each camera's reference frame, prepared for relocating
    the camera's model keypoints, by camera id, and a pool that works on one image set's cameras in parallel."""

    model: Model
    cameras: dict[str, Camera]  # by id
    keypoints: dict[str, np.ndarray]  # per camera, the model keypoints its image estimates use
    normals: dict[str, np.ndarray]  # per camera, their surfaces' world normals (len, 3) in its reference frame
    references: dict[str, Reference]
    tracker: Relocator
    pool: ThreadPoolExecutor  # the cameras of one image set are worked on in parallel (OpenCV releases the GIL)

    @classmethod
    def create(cls, model: Model, pool: ThreadPoolExecutor) -> Prepared:
        """Each camera's keypoints are found in image sets from the model's reference frame. Image estimates use up to
        ``BODY_KEYPOINTS`` of each camera's keypoints on each body the joints move (more add little to a body's
        pose and cost search time), and up to ``BASE_KEYPOINTS`` on the base (its pose is fixed; they tell that
        it is seen) but none on bodies no joint reaches: they cannot inform a joint value. A body's keypoints whose
        reference patch lies on one surface come first (:func:`_on_one_surface`). Where the model has a camera's
        reference depth, it fixes the keypoints' surfaces (:func:`surface_normals`)."""
        k = model.kinematics
        tracker = Relocator(KltTracker(SPARSE))
        cameras = {c.id: c for c in cameras_from_dicts(model.doc["cameras"])} if model.doc["cameras"] else {}
        keypoints, normals, refs = {}, {}, {}
        for i, cid in enumerate(model.camera_ids):
            mine = model.camera == i
            depth_mm = model.reference_depth_mm(cid)
            depth = None if depth_mm is None else depth_from_mm(depth_mm)
            first = mine & _on_one_surface(model.uv, depth)
            bodies = [_preferred(first & (k.body == b), mine & (k.body == b), BODY_KEYPOINTS) for b in k.children]
            base = spread(np.flatnonzero(mine & (k.body == k.base)), BASE_KEYPOINTS)
            keypoints[cid] = sel = np.sort(np.concatenate([*bodies, base]))
            image = model.reference_rgb(cid) if len(sel) else None
            if image is not None:
                refs[cid] = tracker.reference(image, model.uv[sel])
            normals[cid] = np.full((len(sel), 3), np.nan)
            if depth is not None and cid in cameras:
                normals[cid] = surface_normals(cameras[cid], model.uv[sel], depth)
        return cls(model, cameras, keypoints, normals, refs, tracker, pool)


def _on_one_surface(uv: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
    """(N,) bool: the keypoints at ``uv`` (N, 2) whose patch in the reference frame (its ``depth`` (H, W) metres)
    lies on one surface (:func:`~services.tracker.lift.query_mask`; all where there is no reference depth).
    Learning takes a moving link's keypoints nearer its silhouette too (small links get some); a jump's search
    warps reference patches far, and one holding background then matches wrongly (18 deg off on the test
    scene's last sets)."""
    if depth is None:
        return np.ones(len(uv), bool)
    mask = query_mask(depth, LiftConfig())
    u = np.clip(np.rint(uv[:, 0]).astype(int), 0, mask.shape[1] - 1)
    v = np.clip(np.rint(uv[:, 1]).astype(int), 0, mask.shape[0] - 1)
    return mask[v, u]


def _preferred(first: np.ndarray, allowed: np.ndarray, n: int) -> np.ndarray:
    """Up to ``n`` indices of ``allowed`` (N,) bool, spread evenly: those of ``first`` before the others."""
    best = spread(np.flatnonzero(first), n)
    return np.concatenate([best, spread(np.flatnonzero(allowed & ~first), n - len(best))])


@dataclass(frozen=True)
class Last:
    """Where the last estimate of a model left off: its joint values (None until all were seen) and where each
    camera last saw the model's keypoints. One stream of image sets is followed."""

    positions: np.ndarray | None
    sightings: dict[str, Sighting]
    arrival: int  # of the image set they came from (a number that grows with the image sets' arrival)


def bodies_found(model: Model, est: Estimate) -> dict[int, bool]:
    """Per body of the model, whether ``est`` found it: seen, and every joint value from the base to it given."""
    k = model.kinematics
    given = {k.base: True}  # the base stands still: its pose is known
    for j, (parent, child) in enumerate(zip(k.parents, k.children, strict=True)):  # in chain order
        given[child] = given.get(parent, False) and bool(np.isfinite(est.positions[j]))
    return {b: b in est.bodies_seen and known for b, known in given.items()}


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
        bodies_found=bodies_found(model, est),
    )


def estimate_keypoints(model: Model, points: np.ndarray, seen: np.ndarray) -> JointState:
    """Joint values from 3D keypoints of the model's N keypoints: ``points`` (N, 3) world metres, ``seen`` (N,)."""
    t = time.perf_counter()
    return joint_state(model, estimate(model.kinematics, points, seen), t)


def lift(camera: Camera, seen: Sighting, depth: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the points ``seen`` found, with ``depth`` (H, W) metres (NaN where not found or
    without valid depth); the depth is sampled at the found points alone."""
    at = np.flatnonzero(seen.visible)
    d = sample_depth(depth, seen.uv[at], LiftConfig())
    ok = np.isfinite(d)
    points = np.full((len(seen.uv), 3), np.nan)
    points[at[ok]] = pixel_to_world(camera.K, camera.T_world_cam, seen.uv[at[ok]], d[ok])
    return points


@dataclass(frozen=True)
class Look:
    """One camera's model keypoints ``sel`` in one image pair: where they were searched for from (``start``),
    where they were found, the depth that lifts them and the world points it lifts them to (:func:`lift`,
    lifted once, in the camera's task)."""

    camera: Camera
    sel: np.ndarray
    start: np.ndarray  # (len(sel), 2) pixels
    seen: Sighting
    depth: np.ndarray  # (H, W) metres, NaN invalid
    points: np.ndarray  # (len(sel), 3) world metres, NaN where not found or without valid depth

    @classmethod
    def lifted(cls, camera: Camera, sel: np.ndarray, start: np.ndarray, seen: Sighting, depth: np.ndarray) -> Look:
        return cls(camera, sel, start, seen, depth, lift(camera, seen, depth))


def first_look(
    prepared: Prepared, camera: Camera, sel: np.ndarray, image: np.ndarray, depth_mm: np.ndarray, last: Last | None
) -> Look:
    """The model keypoints ``sel`` found by ``camera`` in one image pair, followed from the ``last`` image set."""
    start = guess(prepared.model, camera, sel, None if last is None else last.positions)
    seen = prepared.tracker.relocate(
        prepared.references[camera.id], image, start, None if last is None else last.sightings.get(camera.id)
    )
    return Look.lifted(camera, sel, start, seen, depth_from_mm(depth_mm))


def second_look(prepared: Prepared, look: Look, positions: np.ndarray) -> Look | None:
    """The points ``look`` lost searched for again where the model puts them at ``positions`` (a first estimate),
    those it puts over ``SECOND_LOOK_PX`` from where the first search started (None where none). After a
    large motion the first search starts far from where the points went; this one starts near, and checks what it
    finds against the reference patches turned as the model predicts."""
    start = guess(prepared.model, look.camera, look.sel, positions)
    todo = ~look.seen.visible & (np.linalg.norm(start - look.start, axis=1) > SECOND_LOOK_PX)
    if not todo.any():
        return None
    warps = predicted_warps(prepared.model, look.camera, look.sel, positions, prepared.normals[look.camera.id])
    seen = prepared.tracker.recover(prepared.references[look.camera.id], look.seen, start, warps, todo)
    return Look.lifted(look.camera, look.sel, start, seen, look.depth)


def jumped(model: Model, looks: list[Look], last: Last) -> np.ndarray:
    """(J,) bool: the joints whose child body the ``last`` image set showed (``JUMP_KEYPOINTS`` of its keypoints
    or more, in the cameras of ``looks``) and of which this set's first look found under ``JUMP_SHARE``: a motion
    since the last set too large to follow. A body not seen then either is hidden (or was searched for in vain)
    and is left to the keypoints' regular search from the reference frame; one with a few keypoints flickers."""
    k = model.kinematics
    before, now = np.zeros(len(k.children), int), np.zeros(len(k.children), int)
    for look in looks:
        if (seen := last.sightings.get(look.camera.id)) is not None:
            body = k.body[look.sel]
            before += [int((body[seen.visible] == c).sum()) for c in k.children]
            now += [int((body[look.seen.visible] == c).sum()) for c in k.children]
    return (before >= JUMP_KEYPOINTS) & (now < JUMP_SHARE * before)


def estimate_looks(model: Model, looks: list[Look], q0: np.ndarray | None) -> Estimate:
    """Joint values from the keypoints all cameras' ``looks`` found, starting at ``q0``."""
    points = np.full((len(model.kinematics.X), 3), np.nan)
    for look in looks:
        points[look.sel] = look.points
    return estimate(model.kinematics, points, np.isfinite(points).all(1), q0)


def estimate_image_set(
    prepared: Prepared,
    pairs: Mapping[str, P],
    decode: Callable[[Camera, P], tuple[np.ndarray, np.ndarray]],
    last: Last | None,
    started: float | None = None,
) -> tuple[JointState, dict[str, Sighting]]:
    """Joint values from one image set: ``pairs`` by camera id, each turned by ``decode`` into the camera's image
    (H, W) uint8 grey and depth (H, W) uint16 mm (checked against the camera there). Each camera's model keypoints
    are followed from where the ``last`` image set showed them, or found from the model's reference frame starting
    where the model puts them at the last estimate, then lifted with the depth: one task per camera, in parallel.
    The joints are estimated from all cameras together. Also returns this set's sightings, the start of the next.
    The latency counts from ``started`` (``time.perf_counter()``; default: now). Raises :class:`EstimationError`
    for a camera the model cannot follow, and whatever ``decode`` raises."""
    t = time.perf_counter() if started is None else started
    model = prepared.model
    for cid in pairs:
        if cid not in prepared.cameras:
            raise EstimationError(f"unknown camera {cid!r}; the model has {sorted(prepared.cameras)}")
        if len(prepared.keypoints[cid]) and cid not in prepared.references:
            raise EstimationError(f"the model has no reference image of camera {cid!r}: it cannot estimate from images")

    def camera(cid: str) -> Look | None:
        image, depth = decode(prepared.cameras[cid], pairs[cid])
        sel = prepared.keypoints[cid]
        if len(sel) == 0:
            return None  # the camera sees none of the keypoints that tell joint values
        return first_look(prepared, prepared.cameras[cid], sel, image, depth, last)

    looks = [look for look in prepared.pool.map(camera, pairs) if look is not None]
    est = estimate_looks(model, looks, None if last is None else last.positions)
    q = est.positions
    refs = prepared.references
    patch = prepared.tracker.tracker.config.search_patch
    cold = last is None  # nothing was followed: what the first look found from the reference pixels is checked
    lost = np.ones(len(q), bool) if last is None else jumped(model, looks, last)
    views = [  # smoothed for the search and the checks below, which a followed set without a jump does not need
        View(
            x.camera,
            x.sel,
            refs[x.camera.id].smooth,
            refs[x.camera.id].queries,
            for_matching(x.seen.gray),
            prepared.normals[x.camera.id],
            x.points,
        )
        for x in looks
        if cold or lost.any()
    ]
    if cold:
        q = np.where(unsupported(model, views, q, patch, found=False), np.nan, q)
    if lost.any() and not np.isfinite(q).all():
        q = place_unseen(model, views, q, patch, lost)
    if lost.any() and np.isfinite(q).any():
        again = list(prepared.pool.map(lambda look: second_look(prepared, look, q), looks))
        if any(x is not None for x in again):
            looks = [look if x is None else x for look, x in zip(looks, again, strict=True)]
            est = estimate_looks(model, looks, q)
    if cold:  # a value the images do not bear out is not given
        views = [replace(v, points=look.points) for v, look in zip(views, looks, strict=True)]
        est = replace(est, positions=np.where(unsupported(model, views, est.positions, patch), np.nan, est.positions))
    sightings = {look.camera.id: look.seen for look in looks}
    return joint_state(model, est, t), sightings
