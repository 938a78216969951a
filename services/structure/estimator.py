"""Joint values from new 3D keypoint observations with a learned model (the learned map from an observation to
the configuration).

Forward kinematics along the chain, with every joint's axis (and point) in the world frame at the reference
configuration: ``T_base = I``, ``T_child = T_parent @ M_j(q_j)`` with ``M_j`` the rotation by ``q_j`` about the
revolute axis through its point, or the translation by ``q_j`` along the prismatic axis. The joint values
minimise the robust (soft-L1) distance between ``T_body(q) x_i`` and the observed keypoints ``y_i`` of every
body seen; bodies with fewer than 3 observed keypoints are reported missing, and joints with no observed body
beyond them are not observable (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from services.structure.rigid import kabsch


@dataclass(frozen=True)
class KinematicModel:
    """What estimation needs: keypoint reference coordinates ``X`` (N, 3) and body labels ``body`` (N,) (-1 for
    unassigned), the base body, and joints in chain order (type, parent, child, axis (3,), point (3,) or None)."""

    X: np.ndarray
    body: np.ndarray
    base: int
    joint_types: list[str]
    parents: list[int]
    children: list[int]
    axes: np.ndarray  # (J, 3)
    points: np.ndarray  # (J, 3), zeros for prismatic joints

    def motion(self, j: int, q: float) -> np.ndarray:
        """``M_j(q)`` (4, 4): the rotation by q about the revolute axis through its point (Rodrigues), or the
        translation by q along the prismatic axis."""
        M = np.eye(4)
        a = self.axes[j]
        if self.joint_types[j] == "revolute":
            K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            R = np.eye(3) + np.sin(q) * K + (1.0 - np.cos(q)) * (K @ K)
            M[:3, :3] = R
            M[:3, 3] = self.points[j] - R @ self.points[j]
        else:
            M[:3, 3] = q * a
        return M

    def body_poses(self, q: np.ndarray) -> dict[int, np.ndarray]:
        """``T_body`` (4, 4) of the base and every chain body at joint values ``q`` (J,)."""
        T = {self.base: np.eye(4)}
        for j, (p, c) in enumerate(zip(self.parents, self.children, strict=True)):
            T[c] = T[p] @ self.motion(j, float(q[j]))
        return T


@dataclass(frozen=True)
class Estimate:
    positions: np.ndarray  # (J,), NaN where not observable
    residual_mm: float  # RMS over the inlier keypoints
    bodies_seen: list[int]
    bodies_missing: list[int]


def spread(idx: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` of the indices ``idx``, evenly spaced along it."""
    return idx if len(idx) <= n else idx[np.linspace(0, len(idx) - 1, n).astype(int)]


def _closed_form(model: KinematicModel, Y: np.ndarray, seen: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Initial joint values from per-body Kabsch poses and their relative motion along the chain."""
    q = q0.copy()
    poses = {model.base: np.eye(4)}
    for b in set(model.children):
        idx = np.flatnonzero((model.body == b) & seen)
        if len(idx) >= 3:
            R, t = kabsch(model.X[idx], Y[idx])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t
            poses[b] = T
    for j, (p, c) in enumerate(zip(model.parents, model.children, strict=True)):
        if p in poses and c in poses:
            rel = np.linalg.inv(poses[p]) @ poses[c]
            if model.joint_types[j] == "revolute":
                q[j] = float(Rotation.from_matrix(rel[:3, :3]).as_rotvec() @ model.axes[j])
            else:
                q[j] = float(rel[:3, 3] @ model.axes[j])
    return q


def estimate(
    model: KinematicModel,
    Y: np.ndarray,
    seen: np.ndarray,
    q0: np.ndarray | None = None,
    scale: float = 0.01,
    per_body: int | None = None,
    max_evaluations: int = 50,
) -> Estimate:
    """Joint values from observations ``Y`` (N, 3) world metres of the model's keypoints, ``seen`` (N,) bool.
    ``q0`` (J,) is a starting point (a previous frame's estimate, say); ``scale`` (m) is where the robust loss
    stops trusting a residual; ``per_body`` caps the keypoints each body contributes (evenly spread) and
    ``max_evaluations`` the solver's work, for speed."""
    J = len(model.children)
    seen = seen & np.isfinite(Y).all(1) & (model.body >= 0)
    counts = {b: int(((model.body == b) & seen).sum()) for b in [model.base, *model.children]}
    visible_bodies = [b for b, c in counts.items() if c >= 3]
    missing = [b for b, c in counts.items() if c < 3]
    # a joint is observable when some body at or beyond it is seen
    beyond = {c: {c} for c in model.children}
    for p, c in reversed(list(zip(model.parents, model.children, strict=True))):
        if p in beyond:
            beyond[p] |= beyond[c]
    observable = np.array([bool(beyond[c] & set(visible_bodies)) for c in model.children])
    q_init = np.zeros(J) if q0 is None else np.nan_to_num(np.asarray(q0, float))
    q_init = _closed_form(model, Y, seen, q_init)
    use = seen & np.isin(model.body, visible_bodies)
    idx = np.flatnonzero(use)
    if per_body is not None and len(idx):
        idx = np.concatenate([spread(idx[model.body[idx] == b], per_body) for b in visible_bodies])
    if J == 0 or not observable.any() or len(idx) == 0:
        return Estimate(np.where(observable, q_init, np.nan), float("nan"), sorted(visible_bodies), sorted(missing))
    Xh = np.c_[model.X[idx], np.ones(len(idx))]
    body = model.body[idx]
    Yi = Y[idx]
    free = np.flatnonzero(observable)

    moved_by = [np.isin(body, sorted(beyond[model.children[j]])) for j in free]  # points each free joint moves

    def pose(qf: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        q = q_init.copy()
        q[free] = qf
        T = model.body_poses(q)
        pred = np.empty((len(idx), 3))
        for b in np.unique(body):
            sel = body == b
            pred[sel] = (Xh[sel] @ T[int(b)].T)[:, :3]
        return pred, T

    def residuals(qf: np.ndarray) -> np.ndarray:
        return (pose(qf)[0] - Yi).ravel()

    def jacobian(qf: np.ndarray) -> np.ndarray:
        """d pred / d q: the joint's current axis a (and point c) in the world frame, a x (p - c) for the points
        a revolute joint moves, a for a prismatic one."""
        pred, T = pose(qf)
        jac = np.zeros((len(idx), 3, len(free)))
        for col, (j, on) in enumerate(zip(free, moved_by, strict=True)):
            parent = T[model.parents[j]]
            a = parent[:3, :3] @ model.axes[j]
            if model.joint_types[j] == "revolute":
                c = parent[:3, :3] @ model.points[j] + parent[:3, 3]
                jac[on, :, col] = np.cross(a, pred[on] - c)
            else:
                jac[on, :, col] = a
        return jac.reshape(-1, len(free))

    sol = least_squares(
        residuals,
        q_init[free],
        jac=jacobian,
        loss="soft_l1",
        f_scale=scale,
        method="trf",
        x_scale=1.0,
        max_nfev=max_evaluations,
    )
    q = q_init.copy()
    q[free] = sol.x
    r = np.linalg.norm(sol.fun.reshape(-1, 3), axis=1)
    inl = r <= 3 * scale
    rms = float(np.sqrt(np.mean(r[inl] ** 2)) * 1000) if inl.any() else float(np.sqrt(np.mean(r**2)) * 1000)
    q[~observable] = np.nan
    return Estimate(q, rms, sorted(visible_bodies), sorted(missing))
