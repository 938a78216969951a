"""Placing joints that an image set's first look could not fix: where a joint's child body was not found (it moved
too far from where the search started, a client's first image set far from the reference configuration), its
value is searched for over the joint's learned range, widened: at each candidate value the model predicts where
the child's keypoints are in each camera and how the image around each moved, and the candidate whose warped
reference patches match best (:func:`~services.tracker.relocate.match_warped`) places the joint. Joints are placed
in chain order, each from its parent's placed pose, so a chain is placed one joint at a time.

Joint values are the model's (radians or metres, relative to its reference frame); pixels are OpenCV's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from services.estimation.predict import guess, predicted_warps
from services.structure.estimator import spread
from services.structure.model_codec import Model
from services.tracker.relocate import RECOVER_RADIUS_PX, match_warped
from shared.rig import Camera

SEARCH_STEP_PX = float(RECOVER_RADIUS_PX)  # the most the child's keypoints move between two candidate values
SEARCH_KEYPOINTS = 24  # per camera, of the child's keypoints, matched at each candidate ...
LEVER_SHARE = 0.3  # ... of those the joint moves in the images at least this share as fast as the fastest
LEVER_STEP = 1e-3  # rad or m: the change of a joint value over which its keypoints' image speed is taken
SEARCH_WIDEN = 0.25  # the learned range is widened by this share of its span on each side
SEARCH_MAX_CANDIDATES = 90
SEARCH_MIN_FOUND = 6  # keypoints, over all cameras, a candidate must match to place a joint
SUPPORT_PX = 3.0  # a joint value is borne out by keypoints matched this close to where it puts them


@dataclass(frozen=True)
class View:
    """One camera's part of an image set: its model keypoints ``sel``, the reference frame (H, W) grey and
    where they are in it (``queries`` (len(sel), 2) pixels), and the new image (H, W) grey; both images as
    :func:`~services.tracker.relocate.for_matching` gives them."""

    camera: Camera
    sel: np.ndarray
    reference: np.ndarray
    queries: np.ndarray
    image: np.ndarray

    def subset(self, m: np.ndarray) -> View:
        return View(self.camera, self.sel[m], self.reference, self.queries[m], self.image)


def candidates(model: Model, j: int, pixels: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Candidate values of joint ``j``: its learned range widened by ``SEARCH_WIDEN``, sampled so that the
    child's keypoints (``pixels(values)``: their predicted pixels (S, M, 2) at S values) move at most ``SEARCH_STEP_PX``
    between neighbours (at most ``SEARCH_MAX_CANDIDATES``)."""
    lo, hi = model.doc["joints"][j]["range"]
    span = max(hi - lo, 1e-6)
    lo, hi = lo - SEARCH_WIDEN * span, hi + SEARCH_WIDEN * span
    if model.joint_types[j] == "revolute" and hi - lo > 2 * np.pi:
        lo, hi = -np.pi, np.pi
    fine = np.linspace(lo, hi, 4 * SEARCH_MAX_CANDIDATES + 1)
    uv = pixels(fine)  # (S, M, 2)
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=-1).max(axis=1))])
    if not path[-1] > 0:
        return fine[[len(fine) // 2]]
    n = int(np.clip(np.ceil(path[-1] / SEARCH_STEP_PX), 1, SEARCH_MAX_CANDIDATES - 1)) + 1
    return np.interp(np.linspace(0.0, path[-1], n), path, fine)


def matches(model: Model, views: Sequence[View], q: np.ndarray, patch: int, within: float = np.inf) -> int:
    """How many of the model's keypoints of ``views`` match, over all cameras, near where the model puts them at
    joint values ``q`` (their reference patches warped as it predicts): found within ``RECOVER_RADIUS_PX``, and
    within ``within`` pixels of the prediction."""
    n = 0
    for v in views:
        uv, W = guess(model, v.camera, v.sel, q), predicted_warps(model, v.camera, v.sel, q)
        pos, ok = match_warped(v.reference, v.queries, v.image, uv, W, patch)
        n += int((ok & (np.linalg.norm(pos - uv, axis=1) <= within)).sum())
    return n


def child_views(model: Model, views: Sequence[View], j: int, q: np.ndarray) -> list[View]:
    """The ``views`` cut to up to ``SEARCH_KEYPOINTS`` each of the keypoints of joint ``j``'s child body that the
    joint moves in the images at least ``LEVER_SHARE`` as fast as the child's fastest, around joint values ``q``
    (NaN as 0): one near the axis of a revolute joint stays where it was over a wide range of values, and
    would bear out any of them. Views left with none are left out."""
    body, child = model.kinematics.body, model.kinematics.children[j]
    mine = [v.subset(np.flatnonzero(body[v.sel] == child)) for v in views]
    mine = [v for v in mine if len(v.sel)]
    Q = with_joint(q, j, np.nan_to_num(q[j]) + np.array([-LEVER_STEP, LEVER_STEP]))
    speed = [np.linalg.norm(np.subtract(*guess(model, v.camera, v.sel, Q)), axis=1) for v in mine]
    fastest = max((float(s.max()) for s in speed), default=0.0)
    out = [
        v.subset(spread(np.flatnonzero(s >= LEVER_SHARE * fastest), SEARCH_KEYPOINTS))
        for v, s in zip(mine, speed, strict=True)
    ]
    return [v for v in out if len(v.sel)]


def with_joint(q: np.ndarray, j: int, values: np.ndarray) -> np.ndarray:
    """(S, J): ``q`` (J,) (NaN as 0) with joint ``j`` at each of ``values`` (S,)."""
    Q = np.repeat(np.nan_to_num(q)[None], len(values), 0)
    Q[:, j] = values
    return Q


def unsupported(model: Model, views: Sequence[View], q: np.ndarray, patch: int) -> np.ndarray:
    """(J,) bool: the joints with a value in ``q`` whose child's keypoints match (:func:`matches`) fewer than
    ``SEARCH_MIN_FOUND`` times within ``SUPPORT_PX`` of where the model puts them at ``q``: a value the images
    do not bear out."""
    k = model.kinematics
    out = np.zeros(len(k.children), bool)
    for j in range(len(k.children)):
        if np.isfinite(q[j]):
            out[j] = (
                matches(model, child_views(model, views, j, q), np.nan_to_num(q), patch, SUPPORT_PX) < SEARCH_MIN_FOUND
            )
    return out


def place_unseen(
    model: Model, views: Sequence[View], q: np.ndarray, patch: int, which: np.ndarray | None = None
) -> np.ndarray:
    """``q`` (J,) with its NaN joints (of ``which`` (J,) bool, default all) placed where the ``views`` show their
    child bodies: each at the candidate value (:func:`candidates`) that matches the most keypoints of its child,
    at least ``SEARCH_MIN_FOUND`` (still NaN where none does, or an earlier joint of the chain is NaN). Keypoints
    are matched with ``patch`` wide patches."""
    k = model.kinematics
    q = np.array(q, np.float64)
    which = np.ones(len(q), bool) if which is None else which
    placed = {k.base}
    for j, (parent, child) in enumerate(zip(k.parents, k.children, strict=True)):
        if np.isfinite(q[j]):
            placed.add(child)
            continue
        if parent not in placed or not which[j]:
            continue
        mine = child_views(model, views, j, q)
        if not mine:
            continue

        def pixels(values: np.ndarray, mine: list[View] = mine, j: int = j) -> np.ndarray:
            Q = with_joint(q, j, values)
            return np.concatenate([guess(model, v.camera, v.sel, Q) for v in mine], axis=1)

        values = candidates(model, j, pixels)
        counts = np.array([matches(model, mine, qv, patch) for qv in with_joint(q, j, values)])
        if counts.max() >= SEARCH_MIN_FOUND:
            q[j] = values[int(np.argmax(counts))]
            placed.add(child)
    return q
