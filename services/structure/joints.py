"""Relative motion of body pairs and joint discovery (OBIK Sec. III, with articulation-model fits in the spirit of
Sturm et al., "A Probabilistic Framework for Learning Kinematic Models of Articulated Objects", JAIR 2011).

For bodies l and m with poses ``T_l(k)``, ``T_m(k)`` (relative to the reference frame), the relative motion is
``R_k = R_l^T R_m``, ``t_k = R_l^T (t_m - t_l)``: how m moves seen from l, in reference-frame world
coordinates, so a joint's axis and point come out in the world frame at the reference frame.

**Degrees of freedom** (the paper's tests): singular values of the stacked translations ``t_k`` and of the
stacked axis-angle vectors ``r_k``; a singular value counts as a DoF when it exceeds the norm of the noise that
the poses carry into the stacked matrix, ``tau = 3 sqrt(sum_k e_k^2)``, where for rotations
``e_k = sqrt(dtheta_l^2 + dtheta_m^2)`` with ``dtheta = rms_residual / (sqrt(n) * gyration_radius)`` per body
and frame, and for translations ``e_k = sqrt(rms_l^2 / n_l + rms_m^2 / n_m)`` (plus the lever of the rotation
noise). Instantaneous centres of rotation ``(R_k - I) c = -t_k`` (least squares per frame) and the spread of
their PCA are kept for the figures.

**Joint models**, fitted to every pair because the paper's tests alone are fragile (parallel axes as on the UR5
make a pair two links apart look 1-DoF in rotation; small motions and noisy singular values blur DoF counts):
- rigid: no relative motion;
- revolute: axis ``a`` = the first singular vector of the axis-angle vectors, angle ``theta_k = r_k . a``, the
  point ``c`` by least squares of ``(R_k - I) c = -t_k`` over all frames;
- prismatic: axis = the first singular vector of the translations, displacement ``d_k = t_k . a``.
Each model predicts where m's keypoints go; its RMS residual (metres) against the observed relative motion
scores it. A pair is ``rigid`` when no DoF is found, ``revolute`` / ``prismatic`` when the DoF test allows it and
that model's residual is within ``fit_tolerance`` of the noise level, else ``none``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.structure.rigid import BodyPoses

MIN_ICR_ANGLE = np.deg2rad(2.0)
RESIDUAL_FLOOR = 1e-4  # metres: no pose fit is trusted beyond a tenth of a millimetre


@dataclass(frozen=True)
class Body:
    """A body's keypoint reference coordinates ``X`` (n, 3) and its poses in the learning frames."""

    X: np.ndarray
    poses: BodyPoses

    @property
    def gyration(self) -> float:
        c = self.X.mean(0)
        return float(np.sqrt(np.mean(np.sum((self.X - c) ** 2, 1))))


@dataclass(frozen=True)
class JointFit:
    parent: int
    child: int
    type: str  # revolute | prismatic | rigid | none
    axis: np.ndarray  # (3,) unit, world, reference frame
    point: np.ndarray | None  # (3,) on a revolute axis
    values: np.ndarray  # (T,) radians or metres, NaN where either pose is missing
    residual: float  # metres, RMS, of the chosen model (of the rigid model for rigid / none)
    noise: float  # metres, the residual a perfect model would leave
    residuals: dict[str, float]
    rot_singular: np.ndarray  # (3,)
    trans_singular: np.ndarray  # (3,)
    rot_dof: int
    trans_dof: int
    icr_spread: np.ndarray  # (3,) PCA singular values of the instantaneous centres (NaN if too few)

    @property
    def cost(self) -> float:
        """How well the joint explains the pair's motion, in units of the noise level (lower is better)."""
        return self.residual / max(self.noise, 1e-6)


def relative_motion(l: Body, m: Body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames (K,) where both poses exist, and the relative rotations (K, 3, 3) and translations (K, 3)."""
    k = np.flatnonzero(l.poses.valid & m.poses.valid)
    Rl, tl = l.poses.R[k], l.poses.t[k]
    Rt = np.swapaxes(Rl, 1, 2)
    return k, Rt @ m.poses.R[k], np.einsum("kij,kj->ki", Rt, m.poses.t[k] - tl)


def _sample(X: np.ndarray, n: int = 60) -> np.ndarray:
    if len(X) <= n:
        return X
    return X[np.linspace(0, len(X) - 1, n).astype(int)]


def _orient(a: np.ndarray) -> np.ndarray:
    """A deterministic sign for an axis: its largest component positive."""
    return a if a[np.argmax(np.abs(a))] >= 0 else -a


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, -1)))) if a.size else float("inf")


def _noise_levels(l: Body, m: Body, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-frame rotation (rad) and translation (m) noise of the relative motion, and the point-residual
    level (m) a perfect joint model leaves."""
    nl, nm = max(len(l.X), 1), max(len(m.X), 1)
    rl = np.maximum(l.poses.residual[k], RESIDUAL_FLOOR)
    rm = np.maximum(m.poses.residual[k], RESIDUAL_FLOOR)
    dth = np.sqrt((rl / (np.sqrt(nl) * max(l.gyration, 1e-3))) ** 2 + (rm / (np.sqrt(nm) * max(m.gyration, 1e-3))) ** 2)
    lever = np.linalg.norm(m.X.mean(0) - l.X.mean(0))
    dt = np.sqrt(rl**2 / nl + rm**2 / nm + (dth * lever) ** 2)
    point = float(np.sqrt(np.mean(dt**2 + (dth * m.gyration) ** 2)))
    return dth, dt, point


def analyse_pair(parent: int, child: int, l: Body, m: Body, frames: int, fit_tolerance: float = 3.0) -> JointFit:
    """Fit rigid, revolute and prismatic models to the motion of ``m`` relative to ``l``."""
    k, R, t = relative_motion(l, m)
    nan3 = np.full(3, np.nan)
    values = np.full(frames, np.nan)
    if len(k) < 5:
        return JointFit(parent, child, "none", nan3, None, values, np.inf, np.inf, {}, nan3, nan3, 0, 0, nan3)
    X = _sample(m.X)
    observed = X @ np.swapaxes(R, 1, 2) + t[:, None]
    dth, dt, noise = _noise_levels(l, m, k)
    rotvec = Rotation.from_matrix(R).as_rotvec()
    rot_sv = np.linalg.svd(rotvec, compute_uv=False)
    trans_sv = np.linalg.svd(t, compute_uv=False)
    tau_rot = 3 * np.sqrt(np.sum(dth**2))
    tau_tr = 3 * np.sqrt(np.sum(dt**2))
    rot_dof = int((rot_sv > tau_rot).sum())
    trans_dof = int((trans_sv > tau_tr).sum())

    residuals = {"rigid": _rms(observed, X[None])}
    # revolute
    a_rev = _orient(np.linalg.svd(rotvec)[2][0])
    theta = rotvec @ a_rev
    A = (R - np.eye(3)).reshape(-1, 3)
    c = np.linalg.lstsq(A, -t.reshape(-1), rcond=None)[0]
    centroid = X.mean(0)
    c = c + a_rev * np.dot(centroid - c, a_rev)  # the point on the axis nearest the child's keypoints
    R_model = Rotation.from_rotvec(theta[:, None] * a_rev).as_matrix()
    pred_rev = (X - c) @ np.swapaxes(R_model, 1, 2) + c
    residuals["revolute"] = _rms(observed, pred_rev)
    # prismatic
    a_pri = _orient(np.linalg.svd(t)[2][0])
    d = t @ a_pri
    residuals["prismatic"] = _rms(observed, X[None] + d[:, None, None] * a_pri)

    icr = []
    for Rk, tk, th in zip(R, t, np.abs(theta), strict=True):
        if th > MIN_ICR_ANGLE:
            ck = np.linalg.lstsq(Rk - np.eye(3), -tk, rcond=None)[0]
            icr.append(ck - a_rev * np.dot(ck, a_rev))
    icr_spread = (
        np.linalg.svd(np.array(icr) - np.mean(icr, 0), compute_uv=False) / np.sqrt(len(icr)) if len(icr) >= 3 else nan3
    )

    limit = fit_tolerance * noise + 0.001
    if rot_dof == 0 and trans_dof == 0:
        kind = "rigid"
    elif rot_dof >= 1 and residuals["revolute"] <= limit and residuals["revolute"] <= residuals["prismatic"]:
        kind = "revolute"
    elif rot_dof <= 1 and trans_dof >= 1 and residuals["prismatic"] <= limit:
        kind = "prismatic"
    elif residuals["rigid"] <= limit:
        kind = "rigid"
    else:
        kind = "none"
    if kind == "revolute":
        values[k] = theta
        return JointFit(
            parent,
            child,
            kind,
            a_rev,
            c,
            values,
            residuals["revolute"],
            noise,
            residuals,
            rot_sv,
            trans_sv,
            rot_dof,
            trans_dof,
            icr_spread,
        )
    if kind == "prismatic":
        values[k] = d
        return JointFit(
            parent,
            child,
            kind,
            a_pri,
            None,
            values,
            residuals["prismatic"],
            noise,
            residuals,
            rot_sv,
            trans_sv,
            rot_dof,
            trans_dof,
            icr_spread,
        )
    best = min(residuals["revolute"], residuals["prismatic"]) if kind == "none" else residuals["rigid"]
    return JointFit(
        parent,
        child,
        kind,
        a_rev,
        None,
        values,
        best,
        noise,
        residuals,
        rot_sv,
        trans_sv,
        rot_dof,
        trans_dof,
        icr_spread,
    )
