"""The measurement noise that the rigidity test compares against: a standard deviation per track (metres, per
axis) and the degrees of freedom behind it.

- **From a static sequence** (``--static``, what the paper does): each static track's robust per-axis deviation
  over time; since depth noise grows with distance (the sensor model of Nguyen et al.: ``a + b (z - 0.4)^2``),
  a robust fit of ``sigma(z) = a + b z^2`` against the track's depth in its camera carries the level over to
  the learning tracks. Degrees of freedom: the static frames.
- **Fallback, no static sequence**: each track's own high-frequency jitter. Second differences
  ``p[k+1] - 2 p[k] + p[k-1]`` of a smoothly moving point are noise with variance ``6 sigma^2`` plus a small
  motion term; their robust deviation over the track's visible triples gives sigma. Degrees of freedom: the
  triples used. Motion blurs this upwards a little, which only makes the test more lenient.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.geometry import invert_transform, transform_points
from shared.rig import Camera
from shared.tracks import Tracks3D

MAD_TO_SIGMA = 1.4826
FLOOR_M = 0.0005  # no track is trusted below half a millimetre


@dataclass(frozen=True)
class NoiseModel:
    sigma: np.ndarray  # (N,) metres, per axis
    dof: int  # degrees of freedom of the noise estimate
    source: str  # "static" | "jitter"

    def pair_sigma(self) -> np.ndarray:
        """(N, N) expected deviation of the distance of a rigid pair: sqrt(sigma_i^2 + sigma_j^2)."""
        s2 = np.square(self.sigma)
        return np.sqrt(s2[:, None] + s2[None, :]).astype(np.float32)


def _robust_sigma(x: np.ndarray, axis: int) -> np.ndarray:
    med = np.nanmedian(x, axis=axis, keepdims=True)
    return MAD_TO_SIGMA * np.nanmedian(np.abs(x - med), axis=axis)


def track_depths(tracks: Tracks3D, cameras: list[Camera]) -> np.ndarray:
    """Median depth (N,) of each track in its camera; NaN where the camera is unknown."""
    depth = np.full(tracks.count, np.nan)
    by_id = {c.id: c for c in cameras}
    med = np.nanmedian(np.where(tracks.visible[..., None], tracks.points, np.nan), axis=0)
    for ci, cid in enumerate(tracks.camera_ids):
        cam = by_id.get(cid)
        sel = tracks.camera == ci
        if cam is not None and sel.any():
            depth[sel] = transform_points(invert_transform(cam.T_world_cam), med[sel])[:, 2]
    return depth


def from_jitter(tracks: Tracks3D) -> NoiseModel:
    p = np.where(tracks.visible[..., None], tracks.points, np.nan)
    second = p[2:] - 2 * p[1:-1] + p[:-2]  # NaN unless three consecutive observations
    sigma = np.nanmedian(_robust_sigma(second, axis=0), axis=-1) / np.sqrt(6.0)
    fallback = np.nanmedian(sigma) if np.isfinite(sigma).any() else 0.003
    sigma = np.where(np.isfinite(sigma), sigma, fallback)
    triples = int(np.median(np.isfinite(second[..., 0]).sum(0)))
    return NoiseModel(np.maximum(sigma, FLOOR_M), max(triples, 2), "jitter")


def from_static(static: Tracks3D, tracks: Tracks3D, cameras: list[Camera]) -> NoiseModel:
    """Noise of ``tracks`` from a static recording's tracks (see the module docstring)."""
    if static.frames < 5:
        raise ValueError(f"the static sequence has {static.frames} frames; at least 5 are needed for the noise level")
    p = np.where(static.visible[..., None], static.points, np.nan)
    enough = static.visible.sum(0) >= 5
    if enough.sum() < 10:
        raise ValueError("the static sequence has fewer than 10 tracks seen in 5 frames: no noise level")
    s_static = np.nanmedian(_robust_sigma(p[:, enough], axis=0), axis=-1)
    z_static = track_depths(static, cameras)[enough]
    ok = np.isfinite(z_static) & np.isfinite(s_static)
    z_tracks = track_depths(tracks, cameras)
    if ok.sum() >= 10:
        A = np.stack([np.ones(ok.sum()), z_static[ok] ** 2], 1)
        coef = np.linalg.lstsq(A, s_static[ok], rcond=None)[0]
        for _ in range(3):  # robust refit: drop points far off the curve
            r = s_static[ok] - A @ coef
            keep = np.abs(r) <= 3 * MAD_TO_SIGMA * np.median(np.abs(r - np.median(r))) + 1e-9
            coef = np.linalg.lstsq(A[keep], s_static[ok][keep], rcond=None)[0]
        sigma = coef[0] + coef[1] * np.nan_to_num(z_tracks, nan=np.nanmedian(z_static)) ** 2
    else:
        sigma = np.full(tracks.count, np.nanmedian(s_static))
    return NoiseModel(np.maximum(sigma, FLOOR_M).astype(np.float64), int(static.frames), "static")
