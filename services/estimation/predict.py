"""Where a learned model puts its keypoints in a camera at given joint values: their pixels (:func:`guess`) and
the image motion around each from the model's reference frame (:func:`predicted_warps`), the starting points and
patch warps of every search for them.

Pixels are OpenCV's (x right, y down); joint values in radians or metres relative to the model's reference frame.
"""

from __future__ import annotations

import numpy as np

from services.structure.model_codec import Model
from shared.geometry import pixel_to_world, world_to_pixel
from shared.rig import Camera

WARP_STEP_PX = 2.0  # half the pixel step of the numerical image-motion Jacobians


def keypoint_poses(model: Model, sel: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The poses of the bodies of the model's keypoints ``sel`` at joint values ``q`` (..., J): rotations
    (..., len(sel), 3, 3) and translations (..., len(sel), 3), from the model's reference frame."""
    k = model.kinematics
    poses = k.poses(q)
    bodies, at = np.unique(k.body[sel], return_inverse=True)
    R = np.stack([poses[b][0] for b in bodies], -3)[..., at, :, :]
    t = np.stack([poses[b][1] for b in bodies], -2)[..., at, :]
    return R, t


def guess(model: Model, camera: Camera, sel: np.ndarray, q0: np.ndarray | None) -> np.ndarray:
    """Where the model puts its keypoints ``sel`` in ``camera`` at joint values ``q0`` (..., J): pixels
    (..., len(sel), 2), the reference pixels where they are not in front of the camera, or without ``q0``."""
    uv = model.uv[sel].astype(np.float64)
    if q0 is None:
        return uv
    R, t = keypoint_poses(model, sel, q0)
    X = model.kinematics.X[sel]
    proj, _ = world_to_pixel(camera.K, camera.T_world_cam, np.einsum("...nij,nj->...ni", R, X) + t)
    return np.where(np.isfinite(proj), proj, uv)


def predicted_warps(model: Model, camera: Camera, sel: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(len(sel), 2, 2) image-motion Jacobians from the model's reference frame to joint values ``q`` around its
    keypoints ``sel`` in ``camera``: the reference image near each keypoint taken as a plane facing the camera at
    the keypoint's depth, moved with its body (at the reference frame every body is where the model's points are)."""
    R, t = keypoint_poses(model, sel, q)
    uv = model.uv[sel].astype(np.float64)
    _, z = world_to_pixel(camera.K, camera.T_world_cam, model.kinematics.X[sel])
    columns = []
    for step in np.eye(2) * WARP_STEP_PX:
        ends = [pixel_to_world(camera.K, camera.T_world_cam, uv + s * step, z) for s in (1, -1)]
        moved = [world_to_pixel(camera.K, camera.T_world_cam, np.einsum("nij,nj->ni", R, e) + t)[0] for e in ends]
        columns.append((moved[0] - moved[1]) / (2 * WARP_STEP_PX))
    J = np.stack(columns, axis=2)
    return np.where(np.isfinite(J), J, np.eye(2))
