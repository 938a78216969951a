"""Observations of a model's keypoints in new data: 3D keypoints of the model's tracks in every frame of a
dataset, found by tracking each camera's keypoints from the model's stored reference frame through the new
frames (the new sequence should start near the reference configuration, as every simulated trajectory does),
and the joint estimates of a whole sequence."""

from __future__ import annotations

import numpy as np

from services.structure.estimator import Estimates, estimate_frames
from services.structure.model_codec import Model, ModelError
from services.tracker.klt import KltTracker
from services.tracker.lift import LiftConfig, lift_camera
from shared.dataset import Dataset, depth_from_mm


def observe_dataset(model: Model, dataset: Dataset, frames: range) -> tuple[np.ndarray, np.ndarray]:
    """Points (F, N, 3) and visibility (F, N) of the model's N keypoints in ``frames`` of ``dataset``."""
    if not model.reference:
        raise ModelError("the model has no reference images: learn it from a dataset to estimate from images")
    F, N = len(frames), len(model.camera)
    points = np.full((F, N, 3), np.nan, np.float32)
    visible = np.zeros((F, N), bool)
    for ci, cid in enumerate(model.camera_ids):
        sel = np.flatnonzero(model.camera == ci)
        if len(sel) == 0:
            continue
        cam = dataset.camera(cid)
        rgb, depth = dataset.load_camera(cid, frames)
        ref_rgb, ref_depth_mm = model.reference_rgb(cid), model.reference_depth_mm(cid)
        if ref_rgb is None or ref_depth_mm is None:
            raise ModelError(f"the model has no readable reference images of camera {cid}")
        ref_depth = depth_from_mm(ref_depth_mm)
        if ref_rgb.shape != rgb.shape[1:]:
            raise ModelError(
                f"camera {cid}: images are {rgb.shape[2]}x{rgb.shape[1]}, the model's are {ref_rgb.shape[1]}x{ref_rgb.shape[0]}"
            )
        seq = np.concatenate([ref_rgb[None], rgb])
        t2d = KltTracker().track(seq, model.uv[sel], 0)
        lifted = lift_camera(
            cam, t2d.uv, t2d.visible, np.concatenate([ref_depth[None], depth]), t2d.descriptors, LiftConfig()
        )
        points[:, sel] = lifted.points[1:]
        visible[:, sel] = lifted.visible[1:]
    return points, visible


def estimate_sequence(model: Model, points: np.ndarray, visible: np.ndarray) -> Estimates:
    """Joint estimates of a sequence of observations ``points`` (F, N, 3) with ``visible`` (F, N)."""
    if points.shape[1] != len(model.kinematics.X):
        raise ModelError(f"the observations have {points.shape[1]} keypoints, the model has {len(model.kinematics.X)}")
    return estimate_frames(model.kinematics, points, visible, sequence=True)
