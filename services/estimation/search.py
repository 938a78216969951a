"""Placing joints that an image set's first look could not fix: where a joint's child body was not found (it moved
too far from where the search started, a client's first image set far from the reference configuration), its
value is searched for over the joint's learned range, widened: at each candidate value the model predicts where
the child's keypoints are in each camera and how the image around each moved (each keypoint's surface turned with
its body, :func:`~services.estimation.predict.predicted_warps`), and the candidate whose warped reference patches
match best near where it puts them (:func:`~services.tracker.relocate.match_warped`) places the joint, refined
between its neighbours. Joints are placed in chain order, each from its parent's placed pose; a joint whose own
child cannot place it (a wrist turning about its own axis) is placed together with the next joint.

Joint values are the model's (radians or metres, relative to its reference frame); pixels are OpenCV's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from services.estimation.predict import guess, keypoint_points, predicted_warps
from services.structure.estimator import spread
from services.structure.model_codec import Model
from services.tracker.relocate import RECOVER_RADIUS_PX, match_warped
from shared.rig import Camera

SEARCH_RADIUS_PX = 8  # how far from where a candidate value puts a keypoint its warped patch is matched
SEARCH_STEP_PX = float(SEARCH_RADIUS_PX)  # the most the child's keypoints move between two candidate values ...
SEARCH_STEP_RAD = np.deg2rad(3.0)  # ... and the most a revolute joint turns between them
SEARCH_FINE = 3  # steps between the best candidate's neighbours, searched once more
WIDE_RADIUS = {False: SEARCH_RADIUS_PX, True: RECOVER_RADIUS_PX}  # a coarse search's match radius, by ``wide``
PAIR_STRIDE = 2  # two joints placed together are searched over every this-th candidate of each
SEARCH_KEYPOINTS = 24  # per camera, of the child's keypoints, matched at each candidate ...
LEVER_SHARE = 0.3  # ... of those the joint moves in the images at least this share as fast as the fastest ...
LEVER_PX_PER_RAD = 60.0  # ... or at least this fast (a degree's turn moves them a pixel)
VISIBLE_AREA = 0.2  # a keypoint whose surface a candidate shrinks below this share in the image is hidden there
LEVER_STEP = 1e-3  # rad or m: the change of a joint value over which its keypoints' image speed is taken
SEARCH_WIDEN = 0.25  # the learned range is widened by this share of its span on each side ...
WIDE_WIDEN = 1.0  # ... or this, where nothing placed the joint within it
SEARCH_MAX_CANDIDATES = 90
SEARCH_MIN_FOUND = 6  # keypoints, over all cameras, a candidate must match to place a joint
SUPPORT_PX = 3.0  # a joint value is borne out by keypoints matched this close to where it puts them ...
SUPPORT_M = 0.01  # ... or found by the image set's looks this close to where it puts them (world)


@dataclass(frozen=True)
class View:
    """One camera's part of an image set: its model keypoints ``sel``, the reference frame (H, W) grey and
    where they are in it (``queries`` (len(sel), 2) pixels), and the new image (H, W) grey; both images as
    :func:`~services.tracker.relocate.for_matching` gives them; the world normals (len(sel), 3) of the keypoints'
    surfaces in the reference frame (NaN where not known; :func:`~services.estimation.predict.surface_normals`);
    and the world points (len(sel), 3) the image set's looks found them at (NaN where they found none)."""

    camera: Camera
    sel: np.ndarray
    reference: np.ndarray
    queries: np.ndarray
    image: np.ndarray
    normals: np.ndarray
    points: np.ndarray

    def subset(self, m: np.ndarray) -> View:
        return View(
            self.camera, self.sel[m], self.reference, self.queries[m], self.image, self.normals[m], self.points[m]
        )


def candidates(model: Model, j: int, pixels: Callable[[np.ndarray], np.ndarray], wide: bool = False) -> np.ndarray:
    """Candidate values of joint ``j``: its learned range widened by ``SEARCH_WIDEN``, sampled so that the
    child's keypoints (``pixels(values)``: their predicted pixels (S, M, 2) at S values) move at most ``SEARCH_STEP_PX``
    between neighbours, and a revolute joint turns at most ``SEARCH_STEP_RAD`` (at most ``SEARCH_MAX_CANDIDATES``):
    the warped reference patches match where the child's keypoints are only near the joint's true value, where
    they look as they do in the image; a child near the joint's axis, as a wrist is, moves little in the image.
    ``wide``: the range widened by ``WIDE_WIDEN``, stepped by ``RECOVER_RADIUS_PX`` pixels alone (a coarse look
    for a value beyond the learned range)."""
    lo, hi = model.doc["joints"][j]["range"]
    span = max(hi - lo, 1e-6)
    widen = WIDE_WIDEN if wide else SEARCH_WIDEN
    lo, hi = lo - widen * span, hi + widen * span
    if model.joint_types[j] == "revolute" and hi - lo > 2 * np.pi:
        lo, hi = -np.pi, np.pi
    fine = np.linspace(lo, hi, 4 * SEARCH_MAX_CANDIDATES + 1)
    uv = pixels(fine)  # (S, M, 2)
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=-1).max(axis=1))])
    if not path[-1] > 0:
        return fine[[len(fine) // 2]]
    steps = path[-1] / (RECOVER_RADIUS_PX if wide else SEARCH_STEP_PX)
    if model.joint_types[j] == "revolute" and not wide:
        steps = max(steps, (hi - lo) / SEARCH_STEP_RAD)
    n = int(np.clip(np.ceil(steps), 1, SEARCH_MAX_CANDIDATES - 1)) + 1
    return np.interp(np.linspace(0.0, path[-1], n), path, fine)


def offsets(
    model: Model, views: Sequence[View], Q: np.ndarray, patch: int, radius: int = RECOVER_RADIUS_PX
) -> np.ndarray:
    """(S, M): how far (pixels) from where the model puts them at each of the joint values ``Q`` (S, J) the M
    model keypoints of ``views`` (over all cameras, in order) match their reference patches warped as it predicts
    (:func:`~services.tracker.relocate.match_warped`, within ``radius``); inf where they do not, or where the
    warp shrinks the surface below ``VISIBLE_AREA`` (turned away from the camera: hidden behind its body)."""
    out = []
    for v in views:
        UV, W = guess(model, v.camera, v.sel, Q), predicted_warps(model, v.camera, v.sel, Q, v.normals)
        d = np.full(UV.shape[:2], np.inf)
        for s, (uv, w) in enumerate(zip(UV, W, strict=True)):
            m = np.flatnonzero(np.linalg.det(w) >= VISIBLE_AREA)
            if len(m) == 0:
                continue
            pos, ok = match_warped(v.reference, v.queries[m], v.image, uv[m], w[m], patch, radius)
            d[s, m[ok]] = np.linalg.norm(pos - uv[m], axis=1)[ok]
        out.append(d)
    return np.concatenate(out, axis=1) if out else np.zeros((len(Q), 0))


def matches(model: Model, views: Sequence[View], q: np.ndarray, patch: int, within: float = np.inf) -> int:
    """How many of the model's keypoints of ``views`` match, over all cameras, near where the model puts them at
    joint values ``q`` (their reference patches warped as it predicts): found within ``RECOVER_RADIUS_PX``, and
    within ``within`` pixels of the prediction."""
    return int((offsets(model, views, q[None], patch) <= within).sum())


def best(
    model: Model, views: Sequence[View], Q: np.ndarray, patch: int, radius: int = SEARCH_RADIUS_PX
) -> tuple[int, int]:
    """Of the joint values ``Q`` (S, J), the index of the one whose keypoints of ``views`` match closest to where
    it puts them (each found within ``radius`` counts the more the nearer), and how many match there."""
    d = offsets(model, views, Q, patch, radius)
    score = np.clip(1.0 - d / (radius + 1), 0.0, None).sum(1)
    i = int(np.argmax(score))
    return i, int(np.isfinite(d[i]).sum())


def around(values: np.ndarray, i: int) -> np.ndarray:
    """``SEARCH_FINE`` steps between the neighbours of ``values[i]`` (sorted candidates), each side."""
    return np.linspace(values[max(i - 1, 0)], values[min(i + 1, len(values) - 1)], 2 * SEARCH_FINE + 1)


def child_views(model: Model, views: Sequence[View], j: int, q: np.ndarray) -> list[View]:
    """The ``views`` cut to up to ``SEARCH_KEYPOINTS`` each of the keypoints of joint ``j``'s child body that the
    joint moves in the images at least ``LEVER_SHARE`` as fast as the child's fastest, or ``LEVER_PX_PER_RAD``
    (a camera that sees the child along the joint's axis still tells its value), around joint values ``q``
    (NaN as 0): one near the axis of a revolute joint stays where it was over a wide range of values, and
    would bear out any of them. Views left with none are left out."""
    body, child = model.kinematics.body, model.kinematics.children[j]
    mine = [v.subset(np.flatnonzero(body[v.sel] == child)) for v in views]
    mine = [v for v in mine if len(v.sel)]
    Q = with_joint(q, j, np.nan_to_num(q[j]) + np.array([-LEVER_STEP, LEVER_STEP]))
    speed = [np.linalg.norm(np.subtract(*guess(model, v.camera, v.sel, Q)), axis=1) for v in mine]
    fastest = max((float(s.max()) for s in speed), default=0.0)
    out = [
        v.subset(
            spread(np.flatnonzero(s >= min(LEVER_SHARE * fastest, LEVER_PX_PER_RAD * LEVER_STEP)), SEARCH_KEYPOINTS)
        )
        for v, s in zip(mine, speed, strict=True)
    ]
    return [v for v in out if len(v.sel)]


def with_joint(q: np.ndarray, j: int, values: np.ndarray) -> np.ndarray:
    """(S, J): ``q`` (J,) (NaN as 0) with joint ``j`` at each of ``values`` (S,)."""
    Q = np.repeat(np.nan_to_num(q)[None], len(values), 0)
    Q[:, j] = values
    return Q


def unsupported(model: Model, views: Sequence[View], q: np.ndarray, patch: int, found: bool = True) -> np.ndarray:
    """(J,) bool: the joints with a value in ``q`` whose child's keypoints (:func:`child_views`), or where those
    are too few, its child's and the next joint's child's together (as :func:`place_unseen` places a wrist), bear
    it out fewer than ``SEARCH_MIN_FOUND`` times: a keypoint does where its warped reference patch matches
    (:func:`offsets`) within ``SUPPORT_PX`` of where the model puts it at ``q``, or (with ``found``) where the
    looks found it (``View.points``) within ``SUPPORT_M`` of where the model puts it: a value the images do not
    bear out. (The looks, searching where the model put the keypoints, find some whose patches, warped as
    predicted, do not match closely: a small link's surface turned far from the reference frame. A first look
    from the reference pixels is no evidence: there look-alikes are found, and the estimate fitted to them.)"""
    k = model.kinematics
    q0 = np.nan_to_num(q)

    def support(mine: list[View]) -> int:
        matched = offsets(model, mine, q0[None], patch)[0] <= SUPPORT_PX
        near = [np.linalg.norm(v.points - keypoint_points(model, v.sel, q0), axis=1) <= SUPPORT_M for v in mine]
        return int((matched | (found & np.concatenate([np.zeros(0, bool), *near]))).sum())

    out = np.zeros(len(k.children), bool)
    for j in range(len(k.children)):
        if not np.isfinite(q[j]):
            continue
        mine = child_views(model, views, j, q)
        if (n := support(mine)) < SEARCH_MIN_FOUND:
            nxt = [i for i, p in enumerate(k.parents) if p == k.children[j] and np.isfinite(q[i])]
            n += support(child_views(model, views, nxt[0], q)) if nxt else 0
        out[j] = n < SEARCH_MIN_FOUND
    return out


def place_unseen(
    model: Model, views: Sequence[View], q: np.ndarray, patch: int, which: np.ndarray | None = None
) -> np.ndarray:
    """``q`` (J,) with its NaN joints (of ``which`` (J,) bool, default all) placed where the ``views`` show their
    child bodies, down the chain: each at the candidate value (:func:`candidates`) whose child's keypoints match
    best (:func:`best`), then at the best of the values between its neighbours, where at least
    ``SEARCH_MIN_FOUND`` match; where none does, the same from coarser candidates over a wider range (``wide``). A joint whose child does not place it (a wrist link that turns about its own
    axis shows the turn little; its surface may face away) is placed together with the next joint of the chain,
    by their children's keypoints over both joints' candidates (every ``PAIR_STRIDE``-th). Still NaN where none
    does, or an earlier joint of the chain is NaN. Keypoints are matched with ``patch`` wide patches."""
    k = model.kinematics
    q = np.array(q, np.float64)
    which = np.ones(len(q), bool) if which is None else which
    placed = {k.base}

    def values(j: int, mine: list[View], wide: bool = False) -> np.ndarray:
        def pixels(v: np.ndarray) -> np.ndarray:
            Q = with_joint(q, j, v)
            return np.concatenate([guess(model, x.camera, x.sel, Q) for x in mine], axis=1)

        return candidates(model, j, pixels, wide)

    for j, (parent, child) in enumerate(zip(k.parents, k.children, strict=True)):
        if np.isfinite(q[j]):
            placed.add(child)
            continue
        if parent not in placed or not which[j]:
            continue
        mine = child_views(model, views, j, q)
        for wide in (False, True):
            if not mine:
                break
            coarse = values(j, mine, wide)
            fine = around(coarse, best(model, mine, with_joint(q, j, coarse), patch, WIDE_RADIUS[wide])[0])
            i, found = best(model, mine, with_joint(q, j, fine), patch)
            if found >= SEARCH_MIN_FOUND:
                q[j] = fine[i]
                placed.add(child)
                break
        if child in placed:
            continue
        nxt = [n for n, p in enumerate(k.parents) if p == child and which[n] and not np.isfinite(q[n])]
        if nxt and (pair := place_pair(model, views, q, j, nxt[0], patch, values)) is not None:
            q[[j, nxt[0]]] = pair
            placed.update({child, k.children[nxt[0]]})
    return q


def place_pair(
    model: Model,
    views: Sequence[View],
    q: np.ndarray,
    j: int,
    n: int,
    patch: int,
    values: Callable[[int, list[View]], np.ndarray],
) -> np.ndarray | None:
    """Joint ``j`` and its child's joint ``n`` placed together (the others at ``q``): at the pair of their
    candidates (``values(joint, views)``, every ``PAIR_STRIDE``-th) whose children's keypoints match best, then at
    the best pair around it; None where fewer than ``SEARCH_MIN_FOUND`` match there."""
    mine = [*child_views(model, views, j, q), *child_views(model, views, n, q)]
    if not mine:
        return None
    a, b = values(j, mine)[::PAIR_STRIDE], values(n, mine)[::PAIR_STRIDE]

    def grid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        Q = np.repeat(np.nan_to_num(q)[None], len(a) * len(b), 0)
        Q[:, j], Q[:, n] = np.repeat(a, len(b)), np.tile(b, len(a))
        return Q

    i, _ = best(model, mine, grid(a, b), patch)
    a, b = around(a, i // len(b))[::2], around(b, i % len(b))[::2]
    Q = grid(a, b)
    i, found = best(model, mine, Q, patch)
    return Q[i, [j, n]] if found >= SEARCH_MIN_FOUND else None
