"""Refinement of a learned kinematic model over all the learning frames at once (a bundle adjustment).

The joints found pair by pair carry each pair's own noise: a small body's rotations are noisy, so its joint axis
comes out a degree or so off, and every frame's joint values inherit the error. Here the axes (two angles each),
the points on the revolute axes (two offsets across each axis), a rigid correction of each body's keypoint set
(five: not along its own joint's motion, see ``_gauge_bases``) and every frame's joint values are adjusted
together to minimise the robust (Cauchy) distance between where the chain puts each keypoint and where it was
observed, over all frames: a frame's joint values depend on the model, and all frames together pin the model
down; the joints' zeros are then set where the refined model puts the reference frame. Levenberg-Marquardt
with the frames' joint values eliminated by the Schur complement (the normal equations are block-arrow shaped: a
small dense model block, one small block per frame). Every parameter moves bodies rigidly, so the normal
equations come from each body's twist per parameter and the body's weighted point moments (order 0 to 2), at a
cost that does not grow with the keypoints: the axes' twists by forward differences of the bodies' poses, the
others' analytically. A few keypoints per body, spread over it, carry the model."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.structure.estimator import estimate, spread
from services.structure.kinematics import KinematicModel, body_spans, moves, point_moments, predict
from shared.geometry import cross, norm, skew, vee

POINTS_PER_BODY = 80
MAX_FRAMES = 100
ITERATIONS = 12
CONVERGED = 1e-6  # a step that lowers the cost by less than this share ends the refinement
STEP = 1e-6  # forward-difference step of the model parameters (radians of axis tilt, metres of offset)


@dataclass(frozen=True)
class Refined:
    model: KinematicModel
    frames: np.ndarray  # (F,) the learning frames refined on
    values: np.ndarray  # (F, J) their joint values, NaN where not known


def _across(a: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) perpendicular to the unit vector ``a`` and to each other."""
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    u = cross(a, helper)
    u /= norm(u)
    return np.stack([u, cross(a, u)])


def _moved(model: KinematicModel, delta: np.ndarray) -> KinematicModel:
    """The model with each joint's axis tilted by ``delta``'s two angles (and a revolute axis's point shifted
    by its next two offsets, across the axis), in the order of the joints."""
    axes, points = model.axes.copy(), model.points.copy()
    k = 0
    for j, kind in enumerate(model.joint_types):
        basis = _across(model.axes[j])
        a = model.axes[j] + delta[k : k + 2] @ basis
        axes[j] = a / np.linalg.norm(a)
        k += 2
        if kind == "revolute":
            points[j] = model.points[j] + delta[k : k + 2] @ basis
            k += 2
    return dataclasses.replace(model, axes=axes, points=points)


GAUGE = 5  # parameters of a body's keypoint-set correction (see _gauge_bases)


def _gauge_bases(model: KinematicModel, spans: dict[int, slice]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per body of ``spans``, the directions its keypoint set may turn about (3, kw) and shift along (3, ks),
    kw + ks = ``GAUGE``: all but the turn about its own revolute axis, or the shift along its own prismatic axis.
    That motion, with the joint's values shifted in every frame but the reference, fits those frames exactly as
    before: only the reference frame would hold the joint's zero, and the robust loss, once it disagrees, writes
    its residuals off (a wrist's zero drifted by 20 deg so). Pinned, the zero stays where the keypoints'
    coordinates put it, and :func:`rezeroed` then moves it to where the reference frame's estimate does."""
    bases = []
    for b in spans:
        j = model.children.index(b)
        across = _across(model.axes[j]).T
        bases.append((across, np.eye(3)) if model.joint_types[j] == "revolute" else (np.eye(3), across))
    return bases


def _rigid_steps(
    X: np.ndarray, spans: dict[int, slice], delta: np.ndarray, bases: list[tuple[np.ndarray, np.ndarray]]
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per body ``(R, t)``: its keypoints turned about their centroid by the rotation vector ``Bw @ dw`` and
    shifted by ``Bs @ ds``, where ``delta[GAUGE i:GAUGE (i + 1)] = (dw, ds)`` and ``(Bw, Bs) = bases[i]`` (bodies in
    the order of ``spans``), as ``x -> R x + t``."""
    out = {}
    for i, (b, span) in enumerate(spans.items()):
        Bw, Bs = bases[i]
        d = delta[GAUGE * i : GAUGE * (i + 1)]
        kw = Bw.shape[1]
        c = X[span].mean(0)
        R = Rotation.from_rotvec(Bw @ d[:kw]).as_matrix()
        out[b] = (R, c - R @ c + Bs @ d[kw:])
    return out


def _posed(X: np.ndarray, body: np.ndarray, poses: dict[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Keypoints ``X`` (N, 3) of bodies ``body`` (N,), each body's moved by its ``(R, t)`` in ``poses``."""
    out = X.copy()
    for b, (R, t) in poses.items():
        on = body == b
        out[on] = X[on] @ R.T + t
    return out


def _twist(before: tuple[np.ndarray, np.ndarray], after: tuple[np.ndarray, np.ndarray], step: float) -> np.ndarray:
    """The twist (F, 6) ``(w, v)`` that takes poses ``before`` to ``after`` ((F, 3, 3), (F, 3)) per unit of a
    parameter changed by ``step``: a point p of the body moves by ``w x p + v``."""
    (R0, t0), (R1, t1) = before, after
    S = (R1 - R0) @ np.swapaxes(R0, -1, -2) / step
    w = vee(S)
    return np.concatenate([w, (t1 - t0) / step - cross(w, t0)], -1)


def _moments(pred: np.ndarray, e: np.ndarray, w: np.ndarray, spans: dict[int, slice]) -> tuple[np.ndarray, np.ndarray]:
    """Per frame and body, ``sum w G^T G`` (F, B, 6, 6) and ``sum w G^T e`` (F, B, 6) over the body's keypoints p
    with residuals e, where ``G = [-[p]_x, I]`` maps a twist (w, v) to the point's motion: the normal equations'
    share of each body, whatever moves it, from the weighted moments of its points (order 0 to 2)."""
    W, S, Q, E, G = point_moments(pred, e, w, spans)
    M = np.zeros((*W.shape, 6, 6))
    M[..., :3, :3] = np.trace(Q, axis1=-2, axis2=-1)[..., None, None] * np.eye(3) - Q
    M[..., :3, 3:] = skew(S)
    M[..., 3:, :3] = -skew(S)
    M[..., 3:, 3:] = W[..., None, None] * np.eye(3)
    g = np.concatenate([G, E], -1)
    return M, g


def refine(
    model: KinematicModel,
    points: np.ndarray,
    visible: np.ndarray,
    values: np.ndarray,
    reference: int = 0,
    scale: float | np.ndarray = 0.003,
    per_body: int = POINTS_PER_BODY,
    max_frames: int = MAX_FRAMES,
    iterations: int = ITERATIONS,
) -> Refined:
    """The model refined on the learning frames ``points`` (T, N, 3), ``visible`` (T, N) (at most ``max_frames``
    of them, spread over the sequence), together with their joint values, starting from ``values`` (T, J) (NaN
    where a joint is not known: those stay NaN). The joint values of frame ``reference`` stay 0: it defines
    the configuration the keypoints' coordinates are given in. ``scale`` (metres; one, or one per keypoint (N,))
    is where the Cauchy loss stops trusting a residual: about three times the keypoint's noise."""
    J = len(model.children)
    T = len(points)
    frames = np.unique(np.r_[np.linspace(0, T - 1, min(T, max_frames)).astype(int), reference])
    if J == 0:
        return Refined(model, frames, values[frames])
    reference = int(np.searchsorted(frames, reference))
    points, visible, values = points[frames], visible[frames], values[frames]
    keep = [np.flatnonzero((model.body == b) & np.isfinite(model.X).all(1)) for b in model.children]
    idx = np.concatenate([spread(k, per_body) for k in keep])
    idx = idx[np.argsort(model.body[idx], kind="stable")]
    body, X = model.body[idx], model.X[idx]
    spans = body_spans(body)
    s2 = np.square(np.broadcast_to(np.asarray(scale, np.float64), model.body.shape)[idx])
    Y = np.asarray(points[:, idx], np.float64)
    use = np.asarray(visible[:, idx], bool) & np.isfinite(Y).all(-1)
    Y = np.where(use[..., None], Y, 0.0)
    free = np.isfinite(values)
    free[reference] = False
    for j, beyond in enumerate(model.beyond):  # a joint is free in a frame where a body it moves is seen
        free[:, j] &= use[:, np.isin(body, beyond)].any(1)
    q = np.where(free, np.nan_to_num(values), 0.0)
    q[reference] = 0.0
    P_joint = sum(4 if t == "revolute" else 2 for t in model.joint_types)
    P = P_joint + GAUGE * len(spans)
    w_use = use.astype(np.float64)
    F = len(use)
    gauge = {b: (np.eye(3), np.zeros(3)) for b in spans}  # the rigid corrections of each body's keypoints
    moved = moves(model, spans)  # (J, B): the bodies each joint moves

    def cost(pred: np.ndarray) -> float:
        r = norm(pred - Y)
        return float((w_use * np.log1p(r**2 / s2)).sum())

    pred, poses = predict(model, X, spans, q)
    current = cost(pred)
    damping = 1e-3
    for _ in range(iterations):
        e = np.where(use[..., None], Y - pred, 0.0)
        w = w_use / (s2 + np.sum(e**2, -1))  # the Cauchy loss as reweighted least squares
        Z = np.zeros((F, len(spans), 6, J + P))  # every parameter's twist of every body, per frame
        for j in range(J):
            R, t = poses[model.parents[j]]
            a = R @ model.axes[j]
            revolute = model.joint_types[j] == "revolute"
            twist = np.concatenate([a, -cross(a, R @ model.points[j] + t)] if revolute else [0 * a, a], -1)
            for k in np.flatnonzero(moved[j]):
                Z[:, k, :, j] = twist
        Z[..., :J] *= free[:, None, None, :]
        for p in range(P_joint):
            delta = np.zeros(P_joint)
            delta[p] = STEP
            moved_poses = _moved(model, delta).poses(q)
            for i, b in enumerate(spans):
                Z[:, i, :, J + p] = _twist(poses[b], moved_poses[b], STEP)
        bases = _gauge_bases(model, spans)
        for i, (b, span) in enumerate(spans.items()):  # a keypoint set turned by w and shifted by s: R_b (w x u + s)
            R, t = poses[b]
            m = R @ X[span].mean(0) + t
            Bw, Bs = bases[i]
            col, kw = J + P_joint + GAUGE * i, Bw.shape[1]
            Z[:, i, :3, col : col + kw] = R @ Bw
            Z[:, i, 3:, col : col + kw] = skew(m) @ R @ Bw
            Z[:, i, 3:, col + kw : col + GAUGE] = R @ Bs
        M, g_body = _moments(pred, e, w, spans)
        Zt = np.swapaxes(Z, 2, 3)
        H = (Zt @ (M @ Z)).sum(1)
        g = (Zt @ g_body[..., None]).sum(1)[..., 0]
        V, W, U = H[:, :J, :J], H[:, J:, :J], H[:, J:, J:].sum(0)
        gq, gm = g[:, :J], g[:, J:].sum(0)
        gain = 0.0
        while True:
            Vd = V + (damping * np.einsum("fjj->fj", V) + ~free + 1e-12)[..., None] * np.eye(J)
            Ud = U + (damping * np.diag(U) + 1e-12) * np.eye(P)
            Vinv = np.linalg.inv(Vd)
            WVinv = W @ Vinv
            S = Ud - np.einsum("fpj,frj->pr", WVinv, W)
            dm = np.linalg.solve(S, gm - np.einsum("fpj,fj->p", WVinv, gq))
            dq = (Vinv @ (gq - np.einsum("fpj,p->fj", W, dm))[..., None])[..., 0]
            trial = _moved(model, dm[:P_joint])
            steps = _rigid_steps(X, spans, dm[P_joint:], bases)
            trial_X = _posed(X, body, steps)
            trial_pred, trial_poses = predict(trial, trial_X, spans, q + dq)
            c = cost(trial_pred)
            if c < current:
                gain = (current - c) / current
                model, X, q, pred, poses, current = trial, trial_X, q + dq, trial_pred, trial_poses, c
                gauge = {b: (R @ gauge[b][0], R @ gauge[b][1] + t) for b, (R, t) in steps.items()}
                damping /= 3
                break
            damping *= 4
            if damping > 1e6:
                break
        if damping > 1e6 or gain < CONVERGED:
            break
    model = dataclasses.replace(model, X=_posed(model.X, model.body, gauge))
    zero = np.nan_to_num(estimate(model, points[reference], visible[reference]).positions)
    q[reference] = zero  # where the refined model puts the reference frame: the new zero
    return Refined(rezeroed(model, zero), frames, np.where(np.isfinite(values), q - zero, np.nan))


def rezeroed(model: KinematicModel, zero: np.ndarray) -> KinematicModel:
    """The same mechanism with its joint values counted from ``zero`` (J,): keypoints, axes and axis points
    moved to where ``model`` puts them at ``zero``, so that it predicts at ``q - zero`` what ``model`` predicts
    at ``q`` (rotations about one axis, and shifts along one, add up). The refinement counts from where the
    robust estimate of the reference frame, over all its keypoints, puts the joints: the keypoint sets' fit
    keeps the zero only as well as their coordinates were fitted."""
    poses = model.poses(zero)
    X = _posed(model.X, model.body, poses)
    axes, points = model.axes.copy(), model.points.copy()
    for j, p in enumerate(model.parents):
        R, t = poses[p]
        axes[j], points[j] = R @ model.axes[j], R @ model.points[j] + t
    return dataclasses.replace(model, X=X, axes=axes, points=points)
