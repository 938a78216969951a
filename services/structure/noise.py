"""The measurement noise that the rigidity test compares against: a 3x3 covariance per track (metres^2) and the
degrees of freedom behind it. Depth noise runs along the camera ray and is many times the lateral noise, so
the noise of a pair's distance depends on the pair's direction: ``s0_ij^2 = u^T (C_i + C_j) u`` with ``u`` the
unit vector between the two points in the reference frame.

- **From static frames of the same tracks** (a learning run over the bus plays a static segment first and the
  tracker follows it into the motion): each track's covariance over the static frames, raised to the track's
  jitter in motion where that is larger (tracking a moving point adds noise that standing still does not show).
- **From a separate static recording** (``--static``, what the paper does): the static tracks' deviations as a
  function of depth, ``sigma(z) = a + b z^2`` fitted robustly (the shape of the sensor model of Nguyen et al.),
  carried over to the learning tracks as an isotropic covariance at their depth.
- **Fallback, no static data**: each track's own high-frequency jitter. Second differences
  ``p[k+1] - 2 p[k] + p[k-1]`` of a smoothly moving point are noise with covariance ``6 C`` plus a small motion
  term; their robust covariance over the track's visible triples gives C.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numba
import numpy as np

from shared.geometry import invert_transform, transform_points
from shared.masked import MAD_TO_SIGMA, frame_median
from shared.rig import Camera
from shared.tracks import Tracks3D

FLOOR_M = 0.0003  # no track is trusted below 0.3 mm per axis (1 mm depth steps alone leave 0.29 mm)


@dataclass(frozen=True)
class NoiseModel:
    cov: np.ndarray  # (N, 3, 3) metres^2
    dof: int  # degrees of freedom of the noise estimate
    source: str  # "static" | "static-recording" | "jitter"

    @property
    def sigma(self) -> np.ndarray:
        """(N,) RMS per-axis standard deviation, metres."""
        return np.sqrt(np.trace(self.cov, axis1=1, axis2=2) / 3)

    def at_least(self, other: NoiseModel) -> NoiseModel:
        """Per track the larger (by trace) of this and ``other``: a track moving is at least as noisy as it was
        standing still, and its jitter in motion shows noise that the static frames cannot."""
        larger = np.trace(other.cov, axis1=1, axis2=2) > np.trace(self.cov, axis1=1, axis2=2)
        return NoiseModel(
            np.where(larger[:, None, None], other.cov, self.cov), self.dof, f"{self.source}+{other.source}"
        )

    @property
    def sigma_max(self) -> np.ndarray:
        """(N,) the largest standard deviation of each track in any direction, metres."""
        return np.sqrt(np.linalg.eigvalsh(self.cov)[:, -1])

    def pair_sigma(self, reference_points: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Expected deviation (K,) of the distances of rigid pairs (i[k], j[k]), from their directions in
        ``reference_points`` (N, 3) (isotropic where a point is unknown)."""
        p = np.ascontiguousarray(np.nan_to_num(np.asarray(reference_points, np.float64)))
        cov = np.ascontiguousarray(self.cov, np.float64)
        var = _pair_variance(p, cov, np.asarray(i, np.int64), np.asarray(j, np.int64))
        return np.sqrt(np.maximum(var, 2 * FLOOR_M**2))


@numba.njit(cache=True, nogil=True)
def _pair_variance(p: np.ndarray, cov: np.ndarray, ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
    """``u^T (C_i + C_j) u`` (K,) with ``u`` the unit vector from p[i] to p[j] (isotropic where they coincide)."""
    out = np.empty(len(ii))
    for k in range(len(ii)):
        i, j = ii[k], jj[k]
        u0, u1, u2 = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
        norm = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if norm > 1e-9:
            u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
        else:
            u0 = u1 = u2 = 1.0 / np.sqrt(3.0)
        v = 0.0
        for c in (cov[i], cov[j]):
            v += (
                c[0, 0] * u0 * u0
                + c[1, 1] * u1 * u1
                + c[2, 2] * u2 * u2
                + 2.0 * (c[0, 1] * u0 * u1 + c[0, 2] * u0 * u2 + c[1, 2] * u1 * u2)
            )
        out[k] = v
    return out


def _robust_cov(d: np.ndarray) -> np.ndarray:
    """Covariance (N, 3, 3) of samples ``d`` (S, N, 3) with NaN rows missing, after dropping samples beyond
    3 robust deviations of their track's norm (outliers: mismatches, re-identification jumps)."""
    norm = np.linalg.norm(d, axis=-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # tracks never seen: NaN, replaced by the caller
        med = np.nanmedian(norm, axis=0)
        mad = np.nanmedian(np.abs(norm - med), axis=0)
        keep = np.isfinite(norm) & (norm <= med + 3 * MAD_TO_SIGMA * mad + 1e-9)
        x = np.where(keep[..., None], d - np.nanmean(np.where(keep[..., None], d, np.nan), axis=0), 0.0)
    count = np.maximum(keep.sum(0), 1)
    return np.einsum("sni,snj->nij", x, x) / count[:, None, None]


def _floored(cov: np.ndarray) -> np.ndarray:
    bad = ~np.isfinite(cov).all((1, 2))
    fallback = np.nanmedian(cov[~bad], axis=0) if (~bad).any() else np.eye(3) * 0.003**2
    cov = np.where(bad[:, None, None], fallback, cov)
    return cov + np.eye(3) * FLOOR_M**2


def from_jitter(tracks: Tracks3D) -> NoiseModel:
    p = np.where(tracks.visible[..., None], tracks.points, np.nan).astype(np.float64)
    second = p[2:] - 2 * p[1:-1] + p[:-2]  # NaN unless three consecutive observations
    cov = _robust_cov(second) / 6.0
    triples = int(np.median(np.isfinite(second[..., 0]).sum(0)))
    return NoiseModel(_floored(cov), max(triples, 2), "jitter")


def from_static_frames(tracks: Tracks3D, static_frames: int) -> NoiseModel:
    """Noise of each track from the first ``static_frames`` frames of its own sequence, in which nothing moved."""
    if static_frames < 5:
        raise ValueError(f"{static_frames} static frames are too few for a noise level (at least 5)")
    p = np.where(tracks.visible[:static_frames, :, None], tracks.points[:static_frames], np.nan).astype(np.float64)
    return NoiseModel(_floored(_robust_cov(p)), static_frames, "static")


def track_depths(tracks: Tracks3D, cameras: list[Camera]) -> np.ndarray:
    """Median depth (N,) of each track in its camera; NaN where the camera is unknown."""
    depth = np.full(tracks.count, np.nan)
    by_id = {c.id: c for c in cameras}
    med = frame_median(tracks.points, tracks.visible & np.isfinite(tracks.points).all(-1))
    for ci, cid in enumerate(tracks.camera_ids):
        cam = by_id.get(cid)
        sel = tracks.camera == ci
        if cam is not None and sel.any():
            depth[sel] = transform_points(invert_transform(cam.T_world_cam), med[sel])[:, 2]
    return depth


def from_static(static: Tracks3D, tracks: Tracks3D, cameras: list[Camera]) -> NoiseModel:
    """Noise of ``tracks`` from a separate static recording's tracks (see the module docstring)."""
    if static.frames < 5:
        raise ValueError(f"the static sequence has {static.frames} frames; at least 5 are needed for the noise level")
    enough = static.visible.sum(0) >= 5
    if enough.sum() < 10:
        raise ValueError("the static sequence has fewer than 10 tracks seen in 5 frames: no noise level")
    cov = _robust_cov(np.where(static.visible[..., None], static.points, np.nan)[:, enough].astype(np.float64))
    s_static = np.sqrt(np.trace(cov, axis1=1, axis2=2) / 3)
    z_static = track_depths(static, cameras)[enough]
    ok = np.isfinite(z_static) & np.isfinite(s_static)
    z_tracks = track_depths(tracks, cameras)
    if ok.sum() >= 10:
        A = np.stack([np.ones(ok.sum()), z_static[ok] ** 2], 1)
        keep = np.ones(ok.sum(), bool)
        for _ in range(3):  # robust refit: drop tracks far off the curve
            coef = np.linalg.lstsq(A[keep], s_static[ok][keep], rcond=None)[0]
            r = s_static[ok] - A @ coef
            keep = np.abs(r) <= 3 * MAD_TO_SIGMA * np.median(np.abs(r - np.median(r))) + 1e-9
        sigma = coef[0] + coef[1] * np.nan_to_num(z_tracks, nan=float(np.nanmedian(z_static))) ** 2
    else:
        sigma = np.full(tracks.count, float(np.nanmedian(s_static)))
    sigma = np.maximum(sigma, FLOOR_M)
    return NoiseModel(np.eye(3)[None] * sigma[:, None, None] ** 2, int(static.frames), "static-recording")
