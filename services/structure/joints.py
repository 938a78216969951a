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
- prismatic: axis = the first singular vector of the child's centroid's displacements ``R_k c + t_k - c``,
  displacement ``d_k`` = their component along it.
Each model predicts where m's keypoints go; its RMS residual (metres) against the observed relative motion
scores it. A pair is ``rigid`` when no DoF is found, ``revolute`` / ``prismatic`` when the DoF test allows it and
that model's residual is within ``fit_tolerance`` of the noise level (or below a tenth of the rigid model's:
pose errors of a body are correlated across its keypoints, so the noise level from their scatter runs low),
else ``none``. Residuals are medians over frames, and each model is refitted without the frames it misfits
by more than 3x, so a few bad poses do not decide.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.structure.rigid import BodyPoses
from shared.geometry import rotation_angle

MIN_ICR_ANGLE = np.deg2rad(2.0)
PIVOT_RCOND = 0.1  # directions a pivot's rotations turn about less than this share of the most give it no place
EXPLAINED = 0.1  # a 1-DoF model leaving at most this share of the rigid model's residual fits ...
MAX_UNEXPLAINED = 0.025  # ... as long as that is at most 2.5 cm
MOST = 0.3  # a joint must explain at least 70% of a pair's motion beyond the noise
RESIDUAL_FLOOR = 1e-4  # metres: no pose fit is trusted beyond a tenth of a millimetre
SLACK = 0.001  # metres: relative motion this small is not told from correlated pose errors ...
SLACK_TURN = 0.02  # ... nor, on a body smaller than SLACK / SLACK_TURN, a turn of this many radians at its size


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
    limit: float = float("inf")  # metres: the rigid model's residual up to which the pair is rigid
    pivot_trans_dof: int = 0  # translational freedom left once the rotations are taken about their best fixed point

    @property
    def cost(self) -> float:
        """The share of the pair's motion the joint leaves unexplained (its residual over the rigid model's;
        lower is better). Scale-free, so a noisy body cannot look cheap."""
        return self.residual / max(self.residuals.get("rigid", 0.0), 1e-9)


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


def _frame_rms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame RMS distance (K,) between point sets (K, n, 3)."""
    return np.sqrt(np.mean(np.sum((a - b) ** 2, -1), -1))


def _fit_revolute(
    R: np.ndarray, t: np.ndarray, rotvec: np.ndarray, X: np.ndarray, use: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Axis (3,), point (3,), angles (K,) and per-frame residuals (K,) of a revolute model fitted on frames ``use``."""
    a = _orient(np.linalg.svd(rotvec[use], full_matrices=False)[2][0])
    theta = rotvec @ a
    A = (R[use] - np.eye(3)).reshape(-1, 3)
    c = np.linalg.lstsq(A, -t[use].reshape(-1), rcond=None)[0]
    c = c + a * np.dot(X.mean(0) - c, a)  # the point on the axis nearest the child's keypoints
    R_model = Rotation.from_rotvec(theta[:, None] * a).as_matrix()
    observed = X @ np.swapaxes(R, 1, 2) + t[:, None]
    return a, c, theta, _frame_rms(observed, (X - c) @ np.swapaxes(R_model, 1, 2) + c)


def _fit_prismatic(
    R: np.ndarray, t: np.ndarray, X: np.ndarray, use: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis (3,), displacements (K,) and per-frame residuals (K,) of a prismatic model fitted on ``use``, from
    the displacements of the child's keypoints' centroid ``c``, ``R_k c + t_k - c`` (equal to ``t_k`` for a pure
    translation; unlike ``t_k``, which is the motion of the world origin, not swayed by a pose's rotation noise
    times the child's distance from the origin)."""
    c = X.mean(0)
    moved = R @ c + t - c
    a = _orient(np.linalg.svd(moved[use], full_matrices=False)[2][0])
    d = moved @ a
    observed = X @ np.swapaxes(R, 1, 2) + t[:, None]
    return a, d, _frame_rms(observed, X[None] + d[:, None, None] * a)


def _robust(per_frame: np.ndarray) -> tuple[float, np.ndarray]:
    """A model's residual (the median over frames) and its inlier frames (within 3x of it)."""
    med = float(np.median(per_frame))
    return med, per_frame <= 3 * med + 1e-6


def _noise_levels(l: Body, m: Body, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Per-frame rotation (rad) and translation (m) noise of the relative motion, and the point-residual
    level (m) a perfect joint model leaves at m's keypoints: m's own pose noise there (its centroid's
    translation, its rotation over its gyration radius) and l's carried to them (l's centroid's translation,
    l's rotation over the distance from l's centroid to m's keypoints)."""
    nl, nm = max(len(l.X), 1), max(len(m.X), 1)
    rl = np.maximum(l.poses.residual[k], RESIDUAL_FLOOR)
    rm = np.maximum(m.poses.residual[k], RESIDUAL_FLOOR)
    dth_l = rl / (np.sqrt(nl) * max(l.gyration, 1e-3))
    dth_m = rm / (np.sqrt(nm) * max(m.gyration, 1e-3))
    dth = np.sqrt(dth_l**2 + dth_m**2)
    lever = np.linalg.norm(m.X.mean(0) - l.X.mean(0))
    dt = np.sqrt(rl**2 / nl + rm**2 / nm + (dth * lever) ** 2)
    at_m = rl**2 / nl + rm**2 / nm + (dth_l**2) * (lever**2 + m.gyration**2) + (dth_m * m.gyration) ** 2
    return dth, dt, float(np.sqrt(np.mean(at_m)))


def slack(m: Body) -> float:
    """Metres of relative motion of ``m``'s keypoints that no joint is claimed for beyond the noise: pose errors
    are correlated across a body's keypoints (mostly a turn about its centroid), so the point scatter understates
    them; ``SLACK``, or on a small body ``SLACK_TURN`` radians at its gyration radius."""
    return min(SLACK, SLACK_TURN * m.gyration)


def turn_reach(m: Body, angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Metres (D,) that turns of RMS ``angles`` (D,) about the directions ``axes`` (D, 3) through its centroid move
    ``m``'s keypoints by (RMS): each angle times their gyration radius about its axis (the body's gyration less
    their spread along the axis). A long thin body (a quill, a rod) turned about its own axis moves its points
    little however far it turns: its pose's turn about that axis is the least sure, and correlated tracking
    errors on its surface (a texture sliding round a cylinder) show as a turn that moves no point beyond the
    noise."""
    along = (m.X - m.X.mean(0)) @ axes.T  # (n, D)
    return np.asarray(angles) * np.sqrt(np.maximum(m.gyration**2 - np.mean(along**2, 0), 0.0))


def turn(l: Body, m: Body) -> float:
    """How far (radians) ``m`` turns relative to ``l`` from the reference frame over the frames both are seen
    in: the 95th percentile, which a few poorly posed frames do not set."""
    k, R, _ = relative_motion(l, m)
    if not len(k):
        return 0.0
    return float(np.percentile(rotation_angle(R), 95))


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
    _, rot_sv, rot_dirs = np.linalg.svd(rotvec, full_matrices=False)
    trans_sv = np.linalg.svd(t, compute_uv=False)
    tau_rot = 3 * np.sqrt(np.sum(dth**2))
    tau_tr = 3 * np.sqrt(np.sum(dt**2))
    rot_dof = int(((rot_sv > tau_rot) & (turn_reach(m, rot_sv / np.sqrt(len(k)), rot_dirs) > slack(m))).sum())
    trans_dof = int((trans_sv > tau_tr).sum())
    pivot_trans_dof = (
        int((np.linalg.svd(_about_pivot(R, t), compute_uv=False) > tau_tr).sum()) if rot_dof else trans_dof
    )

    residuals = {"rigid": _robust(_frame_rms(observed, X[None]))[0]}
    everything = np.ones(len(k), bool)
    a_rev, c, theta, r = _fit_revolute(R, t, rotvec, X, everything)
    a_rev, c, theta, r = _fit_revolute(R, t, rotvec, X, _robust(r)[1])  # refit without the outlier frames
    residuals["revolute"] = _robust(r)[0]
    a_pri, d, r = _fit_prismatic(R, t, X, everything)
    a_pri, d, r = _fit_prismatic(R, t, X, _robust(r)[1])
    residuals["prismatic"] = _robust(r)[0]

    turned = np.abs(theta) > MIN_ICR_ANGLE
    if turned.sum() >= 3:  # instantaneous centres, (R_k - I) c_k = -t_k, each taken on the plane normal to the axis
        centres = np.einsum("kij,kj->ki", np.linalg.pinv(R[turned] - np.eye(3)), -t[turned])
        centres -= np.outer(centres @ a_rev, a_rev)
        icr_spread = np.linalg.svd(centres - centres.mean(0), compute_uv=False) / np.sqrt(len(centres))
    else:
        icr_spread = nan3

    limit = min(fit_tolerance * noise + slack(m), MAX_UNEXPLAINED)  # a body too noisy to tell is not a joint

    def excess(r: float) -> float:
        """What a residual holds beyond the noise (they add in quadrature)."""
        return float(np.sqrt(max(r**2 - noise**2, 0.0)))

    def fits(model: str) -> bool:
        """Within the noise, or leaving a tenth of the motion up to a cap; and never leaving most of the motion
        beyond the noise (of a joint excited little above the noise, the noise is most of what is left)."""
        r = residuals[model]
        within = r <= max(limit, min(EXPLAINED * residuals["rigid"], MAX_UNEXPLAINED))
        return within and excess(r) <= MOST * excess(residuals["rigid"])

    if (rot_dof == 0 and trans_dof == 0) or residuals["rigid"] <= limit:
        kind = "rigid"
    elif rot_dof >= 1 and fits("revolute") and residuals["revolute"] <= residuals["prismatic"]:
        kind = "revolute"
    elif rot_dof <= 1 and trans_dof >= 1 and fits("prismatic"):
        kind = "prismatic"
    else:
        kind = "none"
    axis, point, residual = a_rev, None, residuals["rigid"]
    if kind == "revolute":
        values[k], point, residual = theta, c, residuals["revolute"]
    elif kind == "prismatic":
        values[k], axis, residual = d, a_pri, residuals["prismatic"]
    elif kind == "none":
        residual = min(residuals["revolute"], residuals["prismatic"])
    return JointFit(
        parent,
        child,
        kind,
        axis,
        point,
        values,
        residual,
        noise,
        residuals,
        rot_sv,
        trans_sv,
        rot_dof,
        trans_dof,
        icr_spread,
        limit,
        pivot_trans_dof,
    )


def _about_pivot(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The translations (K, 3) left of relative motions ``R`` (K, 3, 3), ``t`` (K, 3) once their rotations are
    taken about the one point c that fits best (``t_k = (I - R_k) c + s_k``, least squares; c along an axis
    that no rotation turns about stays 0): rotations about a point away from the origin (a universal joint, a
    ball) move the origin, which no slide does."""
    A = (np.eye(3) - R).reshape(-1, 3)
    c = np.linalg.lstsq(A, t.reshape(-1), rcond=PIVOT_RCOND)[0]
    return t - np.einsum("kij,j->ki", np.eye(3) - R, c)
