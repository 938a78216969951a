"""Forward kinematics of a learned chain: the :class:`KinematicModel` and where it puts keypoints.

Every joint's axis (and point) is in the world frame at the reference configuration: ``T_base = I``,
``T_child = T_parent @ M_j(q_j)`` with ``M_j`` the rotation by ``q_j`` about the revolute axis through its point, or
the translation by ``q_j`` along the prismatic axis. Keypoints ``X`` (n, 3) are world metres at the reference
configuration; joint values ``q`` (..., J) radians or metres, relative to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

from shared.geometry import skew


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

    def motions(self, j: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``M_j(q)`` as rotations (..., 3, 3) and translations (..., 3) for joint values ``q`` (...,): the rotation
        by q about the revolute axis through its point (Rodrigues), or the translation by q along the prismatic
        axis."""
        q = np.asarray(q, np.float64)
        a = self.axes[j]
        if self.joint_types[j] != "revolute":
            return np.broadcast_to(np.eye(3), (*q.shape, 3, 3)), q[..., None] * a
        K = skew(a)
        R = np.eye(3) + np.sin(q)[..., None, None] * K + (1.0 - np.cos(q))[..., None, None] * (K @ K)
        return R, self.points[j] - R @ self.points[j]

    def poses(self, q: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """``(R, t)`` ((..., 3, 3), (..., 3)) of the base and every chain body at joint values ``q`` (..., J)."""
        q = np.asarray(q, np.float64)
        lead = q.shape[:-1]
        out = {self.base: (np.broadcast_to(np.eye(3), (*lead, 3, 3)), np.zeros((*lead, 3)))}
        for j, (p, c) in enumerate(zip(self.parents, self.children, strict=True)):
            Rp, tp = out[p]
            Rm, tm = self.motions(j, q[..., j])
            out[c] = (Rp @ Rm, (Rp @ tm[..., None])[..., 0] + tp)
        return out

    @cached_property
    def beyond(self) -> list[np.ndarray]:
        """Per joint, the bodies (sorted) that it moves: its child and everything further down the chain."""
        moved = {c: {c} for c in self.children}
        for p, c in reversed(list(zip(self.parents, self.children, strict=True))):
            if p in moved:
                moved[p] |= moved[c]
        return [np.array(sorted(moved[c])) for c in self.children]


def body_spans(body: np.ndarray) -> dict[int, slice]:
    """The keypoints of each body, from body labels ``body`` (n,) sorted by body, as slices."""
    spans = {}
    for b in np.unique(body):
        on = np.flatnonzero(body == b)
        spans[int(b)] = slice(on[0], on[-1] + 1)
    return spans


def predict(
    model: KinematicModel, X: np.ndarray, spans: dict[int, slice], q: np.ndarray
) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """Where the chain puts keypoints ``X`` (n, 3) (bodies' keypoints in ``spans``) at joint values ``q`` (F, J):
    positions (F, n, 3), and the bodies' poses."""
    poses = model.poses(q)
    pred = np.empty((len(q), len(X), 3))
    for b, span in spans.items():
        R, t = poses[b]
        pred[:, span] = X[span] @ np.swapaxes(R, -1, -2) + t[:, None]
    return pred, poses


def point_moments(
    p: np.ndarray, e: np.ndarray, w: np.ndarray, spans: dict[int, slice]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per frame and body (of ``spans``, contiguous keypoints), weighted sums over its keypoints at ``p``
    (F, n, 3) with residuals ``e`` (F, n, 3) and weights ``w`` (F, n): of w (F, B), w p (F, B, 3), w p p^T
    (F, B, 3, 3), w e (F, B, 3) and w p x e (F, B, 3)."""
    bounds = np.array([[s.start, s.stop] for s in spans.values()], np.int64).reshape(-1, 2)
    return _point_moments(
        np.ascontiguousarray(p, np.float64), np.ascontiguousarray(e, np.float64), np.asarray(w, np.float64), bounds
    )


@numba.njit(cache=True, nogil=True)
def _point_moments(
    p: np.ndarray, e: np.ndarray, w: np.ndarray, bounds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    F, B = p.shape[0], len(bounds)
    W, P, Q = np.zeros((F, B)), np.zeros((F, B, 3)), np.zeros((F, B, 3, 3))
    E, G = np.zeros((F, B, 3)), np.zeros((F, B, 3))
    for f in range(F):
        for b in range(B):
            for i in range(bounds[b, 0], bounds[b, 1]):
                wi = w[f, i]
                if wi == 0.0:
                    continue
                x, y, z = p[f, i, 0], p[f, i, 1], p[f, i, 2]
                ex, ey, ez = e[f, i, 0], e[f, i, 1], e[f, i, 2]
                W[f, b] += wi
                P[f, b, 0] += wi * x
                P[f, b, 1] += wi * y
                P[f, b, 2] += wi * z
                for a in range(3):
                    wa = wi * p[f, i, a]
                    Q[f, b, a, 0] += wa * x
                    Q[f, b, a, 1] += wa * y
                    Q[f, b, a, 2] += wa * z
                E[f, b, 0] += wi * ex
                E[f, b, 1] += wi * ey
                E[f, b, 2] += wi * ez
                G[f, b, 0] += wi * (y * ez - z * ey)
                G[f, b, 1] += wi * (z * ex - x * ez)
                G[f, b, 2] += wi * (x * ey - y * ex)
    return W, P, Q, E, G


def moves(model: KinematicModel, spans: dict[int, slice]) -> np.ndarray:
    """(J, B) 1.0 where joint j moves body b (of ``spans``), else 0.0."""
    return np.array([np.isin(list(spans), bb) for bb in model.beyond], np.float64).reshape(-1, len(spans))
