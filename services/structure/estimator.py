"""Joint values from new 3D keypoint observations with a learned model (the learned map from an observation to
the configuration).

Forward kinematics along the chain, with every joint's axis (and point) in the world frame at the reference
configuration: ``T_base = I``, ``T_child = T_parent @ M_j(q_j)`` with ``M_j`` the rotation by ``q_j`` about the
revolute axis through its point, or the translation by ``q_j`` along the prismatic axis. The joint values
minimise the robust (soft-L1, per keypoint) distance between ``T_body(q) x_i`` and the observed keypoints ``y_i``
of every body seen; bodies with fewer than 3 observed keypoints are reported missing, and joints with no observed
body beyond them are not observable (NaN).

Frames are solved together, each on its own: a closed-form start joint by joint down the chain (robust, one
parameter at a time), then damped Gauss-Newton steps on the robustly reweighted least squares
(Levenberg-Marquardt, a step kept only where it lowers the frame's cost) without the keypoints the closed form
found mismatched, all as batched array operations over frames. Revolute values are reported in (-pi, pi]: a full
turn more is the same configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.structure.kinematics import KinematicModel, body_spans, moves, point_moments, predict
from shared.geometry import cross, dot, norm
from shared.masked import row_median

ITERATIONS = 30
TOLERANCE = 1e-6  # radians or metres: when every frame's step is this small, the refinement ends
REFINE_FRAMES = 32  # frames refined together: each on its own, so a block's arrays stay a few MB (N = 3000)


MAX_COORDINATE_M = 1000.0  # world coordinates beyond this are not observations of a mechanism


@dataclass(frozen=True)
class Estimate:
    positions: np.ndarray  # (J,), NaN where not observable
    residual_mm: float  # RMS over the inlier keypoints
    bodies_seen: list[int]
    bodies_missing: list[int]


@dataclass(frozen=True)
class Estimates:
    """Estimates of F frames: ``positions`` (F, J) (NaN where not observable), ``residual_mm`` (F,) RMS over the
    inlier keypoints, ``seen`` (F, B) whether each of ``bodies`` (B,) (the base first, then the chain's) was seen."""

    positions: np.ndarray
    residual_mm: np.ndarray
    bodies: list[int]
    seen: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)

    def __getitem__(self, k: int) -> Estimate:
        seen = [b for b, s in zip(self.bodies, self.seen[k], strict=True) if s]
        missing = [b for b, s in zip(self.bodies, self.seen[k], strict=True) if not s]
        return Estimate(self.positions[k], float(self.residual_mm[k]), sorted(seen), sorted(missing))


def spread(idx: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` of the indices ``idx``, evenly spaced along it."""
    return idx if len(idx) <= n else idx[np.linspace(0, len(idx) - 1, n).astype(int)]


def _closed_form(model: KinematicModel, Y: np.ndarray, seen: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint values (F, J) joint by joint down the chain, each from the keypoints of its child body alone, with
    the parent's pose known from the joints above (NaN where the child is not seen, or the parent's pose is not
    known). Every keypoint of the child, brought into the parent's reference frame, tells the joint value by
    itself: the angle that turns it about the revolute axis onto its observation, or the shift along the
    prismatic axis. Keypoints whose observation is more than ``3 * scale`` off the circle (the line) their
    reference position moves on are mismatched; the others vote, and the value is their weighted median
    (revolute: around their circular mean, weighted by the distance from the axis, at most twice the voters'
    median distance: a far keypoint seen a few degrees out outvoted 3 near ones). A joint value needs 3 votes.
    One parameter per joint: a plain Kabsch pose of a body with a handful of keypoints, or of keypoints near
    one line (a slender link), can be half a turn out about that line, which takes the joint's angle with it.
    Also returns which keypoints (F, N) are mismatched (where the parent's pose is known): more than ``3 *
    scale`` from where the joint's value puts them, or off their circle (line) where it has none."""
    F, J = len(Y), len(model.children)
    q = np.full((F, J), np.nan)
    mismatched = np.zeros(seen.shape, bool)
    poses = {model.base: (np.broadcast_to(np.eye(3), (F, 3, 3)), np.zeros((F, 3)))}
    for j, (p, c) in enumerate(zip(model.parents, model.children, strict=True)):
        Rp, tp = poses[p]
        on = np.flatnonzero(model.body == c)
        if len(on) == 0:
            poses[c] = (np.full((F, 3, 3), np.nan), np.full((F, 3), np.nan))
            continue
        a, revolute = model.axes[j], model.joint_types[j] == "revolute"
        y = np.einsum("fji,fnj->fni", Rp, np.nan_to_num(Y[:, on]) - tp[:, None])  # in the parent's reference frame
        if revolute:
            u, v = model.X[on] - model.points[j], y - model.points[j]
            u_ax, v_ax = u @ a, v @ a
            u_r, v_r = u - u_ax[:, None] * a, v - v_ax[..., None] * a
            radius = norm(u_r)
            off = np.hypot(v_ax - u_ax, norm(v_r) - radius)
            votes = np.arctan2(cross(u_r, v_r) @ a, dot(u_r, v_r))
            weight = radius
        else:
            shift = y - model.X[on]
            votes = shift @ a
            off = norm(shift - votes[..., None] * a)
            weight = np.ones(len(on))
        known = np.isfinite(Rp[:, 0, 0])  # a pose is NaN as a whole where not known
        fits = seen[:, on] & (off <= 3 * scale) & known[:, None]
        w = np.where(fits, weight, 0.0)
        if revolute:  # no single far keypoint outvotes the others
            w = np.fmin(w, 2 * row_median(w, fits)[:, None])
        value = _weighted_median(votes, w, circular=revolute)
        ok = (fits.sum(1) >= 3) & (w.sum(1) > 0)
        q[ok, j] = value[ok]
        Rm, tm = model.motions(j, np.where(ok, value, 0.0))
        far = norm(y - (np.einsum("fij,nj->fni", Rm, model.X[on]) + tm[:, None])) > 3 * scale
        mismatched[:, on] = seen[:, on] & known[:, None] & np.where(ok[:, None], far, off > 3 * scale)
        R = np.where(ok[:, None, None], Rp @ Rm, np.nan)
        poses[c] = (R, np.where(ok[:, None], (Rp @ tm[..., None])[..., 0] + tp, np.nan))
    return q, mismatched


def _weighted_median(values: np.ndarray, weights: np.ndarray, circular: bool = False) -> np.ndarray:
    """Per row of ``values`` (F, n) the weighted median (F,) with ``weights`` (F, n) (zero: left out); with
    ``circular`` (angles), the median of the deviations from the weighted circular mean, added to it."""
    centre = np.zeros(len(values))
    if circular:
        centre = np.arctan2((weights * np.sin(values)).sum(1), (weights * np.cos(values)).sum(1))
        values = np.angle(np.exp(1j * (values - centre[:, None])))
    order = np.argsort(np.where(weights > 0, values, np.inf), axis=1)
    v, w = np.take_along_axis(values, order, 1), np.take_along_axis(weights, order, 1)
    cum = np.cumsum(w, axis=1)
    at = np.minimum((cum < 0.5 * cum[:, -1:]).sum(1), values.shape[1] - 1)
    return centre + v[np.arange(len(v)), at]


def _carried(values: np.ndarray) -> np.ndarray:
    """``values`` (F, J) with each NaN replaced by the last finite value above it in its column (NaN before any)."""
    rows = np.where(np.isfinite(values), np.arange(len(values))[:, None], -1)
    last = np.maximum.accumulate(rows, axis=0)
    out = np.take_along_axis(values, np.maximum(last, 0), axis=0)
    return np.where(last >= 0, out, np.nan)


def _where(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` where the per-frame ``mask`` (F,) holds, else ``b`` (arrays (F, ...))."""
    return np.where(mask.reshape(-1, *([1] * (a.ndim - 1))), a, b)


def normal_equations(
    model: KinematicModel,
    poses: dict[int, tuple[np.ndarray, np.ndarray]],
    spans: dict[int, slice],
    pred: np.ndarray,
    Y: np.ndarray,
    w: np.ndarray,
    M: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton's ``H = J^T W J`` (F, J, J) and ``g = J^T W (y - p)`` (F, J) without the Jacobian: a keypoint
    p that joint j moves has ``dp/dq_j = a_j x (p - c_j)`` (revolute, axis a_j through c_j at the current
    configuration) or ``a_j`` (prismatic), so both sums follow from each body's weighted moments of p (order 0 to
    2), of the residual ``y - p`` and of ``p x (y - p)``; ``spans`` are the bodies' keypoints (contiguous), ``M``
    (J, B) 1 where joint j moves body b of ``spans``."""
    Wb, Pb, Qb, Eb, Gb = point_moments(pred, Y - pred, w, spans)  # (F, B, ...) per body
    # sums over the keypoints that joints j and k both move, (F, J, J, ...)
    W = np.einsum("jb,kb,fb->fjk", M, M, Wb)
    P = np.einsum("jb,kb,fbi->fjki", M, M, Pb)
    Q = np.einsum("jb,kb,fbil->fjkil", M, M, Qb)
    E = np.einsum("jb,fbi->fji", M, Eb)
    G = np.einsum("jb,fbi->fji", M, Gb)
    axis = np.stack([poses[p][0] @ model.axes[j] for j, p in enumerate(model.parents)], 1)  # (F, J, 3)
    centre = np.stack([poses[p][0] @ model.points[j] + poses[p][1] for j, p in enumerate(model.parents)], 1)
    revolute = np.array([t == "revolute" for t in model.joint_types])
    g = np.where(revolute, dot(axis, G - cross(centre, E)), dot(axis, E))
    aa = np.einsum("fji,fki->fjk", axis, axis)
    ac = np.einsum("fji,fki->fjk", axis, centre)  # a_j . c_k
    aP_j = np.einsum("fji,fjki->fjk", axis, P)
    aP_k = np.einsum("fki,fjki->fjk", axis, P)
    # both revolute: (a x u).(b x v) = (a.b)(u.v) - (a.v)(b.u), u = p - c_j, v = p - c_k
    uv = (
        np.einsum("fjkii->fjk", Q)
        - np.einsum("fji,fjki->fjk", centre, P)
        - np.einsum("fki,fjki->fjk", centre, P)
        + W * np.einsum("fji,fki->fjk", centre, centre)
    )
    av_bu = np.einsum("fji,fjkil,fkl->fjk", axis, Q, axis) - ac * aP_k - np.swapaxes(ac, 1, 2) * aP_j
    av_bu += W * ac * np.swapaxes(ac, 1, 2)
    both = aa * uv - av_bu
    # j revolute, k prismatic: (a_j x (p - c_j)) . a_k
    one = dot(cross(axis[:, :, None], P - W[..., None] * centre[:, :, None]), axis[:, None])
    rj, rk = revolute[:, None], revolute[None, :]
    H = np.where(rj & rk, both, np.where(rj, one, np.where(rk, np.swapaxes(one, 1, 2), W * aa)))
    return H, g


def _refine(
    model: KinematicModel,
    X: np.ndarray,
    body: np.ndarray,
    Y: np.ndarray,
    use: np.ndarray,
    q: np.ndarray,
    free: np.ndarray,
    scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the soft-L1 cost of frames ``Y`` (F, n, 3) of keypoints ``X`` (n, 3) on bodies
    ``body`` (n,) (sorted), counted where ``use`` (F, n) (``Y`` 0 elsewhere); only the joints ``free`` (F, J)
    move, from ``q`` (F, J). Returns the joint values (F, J) and the keypoint residuals (F, n) metres."""
    F, J = len(Y), q.shape[1]
    w_use = use.astype(np.float64)
    spans = body_spans(body)
    mask = free[:, :, None] & free[:, None, :]
    moved = moves(model, spans)

    def cost(r: np.ndarray) -> np.ndarray:
        return (w_use * (np.sqrt(1 + (r / scale) ** 2) - 1)).sum(1)

    pred, poses = predict(model, X, spans, q)
    r = norm(pred - Y)
    c = cost(r)
    damping = np.full(F, 1e-3)
    for _ in range(ITERATIONS):
        w = w_use / np.sqrt(1 + (r / scale) ** 2)  # the soft-L1 loss as reweighted least squares
        H, g = normal_equations(model, poses, spans, pred, Y, w, moved)
        H, g = np.where(mask, H, 0.0), np.where(free, g, 0.0)
        diag = np.einsum("faa->fa", H)
        step = np.linalg.solve(H + (damping[:, None] * diag + 1e-12)[..., None] * np.eye(J), g[..., None])[..., 0]
        pred_new, poses_new = predict(model, X, spans, q + step)
        r_new = norm(pred_new - Y)
        c_new = cost(r_new)
        better = c_new < c
        q = _where(better, q + step, q)
        pred = _where(better, pred_new, pred)
        r = _where(better, r_new, r)
        c = _where(better, c_new, c)
        poses = {
            k: (_where(better, poses_new[k][0], R), _where(better, poses_new[k][1], t)) for k, (R, t) in poses.items()
        }
        damping = np.where(better, damping / 3, damping * 4)
        if (np.abs(step).max(1) < TOLERANCE).all():
            break
    return q, r


def estimate_frames(
    model: KinematicModel,
    Y: np.ndarray,
    seen: np.ndarray,
    q0: np.ndarray | None = None,
    scale: float = 0.01,
    sequence: bool = False,
) -> Estimates:
    """Joint values of F frames of observations ``Y`` (F, N, 3) world metres of the model's keypoints, ``seen``
    (F, N) bool. Each frame starts from the closed form where both bodies of a joint are seen; with
    ``sequence`` (the frames follow one another) else from the joint's closed-form value in the last frame that
    had one; else from ``q0`` ((F, J) or (J,); a previous estimate, say; zeros without). ``scale`` (m) is where
    the robust loss stops trusting a residual."""
    Y = np.asarray(Y, np.float64)
    F, J = len(Y), len(model.children)
    with np.errstate(invalid="ignore"):
        near = (np.abs(Y) <= MAX_COORDINATE_M).all(-1)  # farther is no observation of a mechanism (and overflows)
    seen = np.asarray(seen, bool) & near & (model.body >= 0)
    bodies = [model.base, *model.children]
    counts = np.stack([(seen & (model.body == b)).sum(1) for b in bodies], 1)
    visible = counts >= 3
    visible[:, 0] |= not (model.body == model.base).any()  # the world as the base: its pose is known, never seen
    observable = np.stack([visible[:, np.isin(bodies, b)].any(1) for b in model.beyond], 1) if J else visible[:, :0]
    start = np.zeros((F, J)) if q0 is None else np.nan_to_num(np.broadcast_to(np.asarray(q0, np.float64), (F, J)))
    closed, mismatched = _closed_form(model, Y, seen, scale)
    if sequence:
        closed = _carried(closed)
    q = np.where(np.isfinite(closed), closed, start)
    idx = np.flatnonzero(np.isin(model.body, bodies) & seen.any(0))
    idx = idx[np.argsort(model.body[idx], kind="stable")]
    use = seen[:, idx] & ~mismatched[:, idx] & visible[:, [bodies.index(b) for b in model.body[idx]]]
    r = np.full((F, len(idx)), np.nan)
    for f in (slice(s, s + REFINE_FRAMES) for s in range(0, F if J and len(idx) else 0, REFINE_FRAMES)):
        Yf = np.where(use[f, :, None], Y[f][:, idx], 0.0)
        q[f], r[f] = _refine(model, model.X[idx], model.body[idx], Yf, use[f], q[f], observable[f], scale)
    revolute = np.array([t == "revolute" for t in model.joint_types], bool)
    q[:, revolute] = np.angle(np.exp(1j * q[:, revolute]))
    q[~observable] = np.nan
    with np.errstate(all="ignore"):
        r = np.where(use, r, np.nan)
        inlier = r <= 3 * scale
        rms = np.where(inlier.any(1), _rms(np.where(inlier, r, np.nan)), _rms(r)) * 1000
    return Estimates(q, np.asarray(rms, np.float64), bodies, visible)


def _rms(r: np.ndarray) -> np.ndarray:
    """Per row (F,) the RMS of the finite entries of ``r`` (F, n), NaN where none (numpy's nanmean warns)."""
    ok = np.isfinite(r)
    return np.sqrt((np.where(ok, r, 0.0) ** 2).sum(1) / ok.sum(1))


def estimate(
    model: KinematicModel, Y: np.ndarray, seen: np.ndarray, q0: np.ndarray | None = None, scale: float = 0.01
) -> Estimate:
    """Joint values from one observation ``Y`` (N, 3) world metres of the model's keypoints, ``seen`` (N,) bool;
    ``q0`` (J,) as in :func:`estimate_frames`."""
    return estimate_frames(model, Y[None], np.asarray(seen)[None], q0, scale)[0]
