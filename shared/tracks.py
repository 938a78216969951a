"""The tracks file of the contracts and its in-memory form: 3D keypoint tracks fused over cameras.

``.npz`` with ``points`` (T, N, 3) float32 world metres, ``visible`` (T, N) bool; optional ``camera`` (N,) int,
``uv`` (T, N, 2) float32 pixels, ``descriptors`` (N, 32) uint8 (ORB in the reference frame).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

DEPTH_CHECK_FRAMES = 12


def depth_check_frames(frames: int, count: int = DEPTH_CHECK_FRAMES) -> np.ndarray:
    """Which of ``frames`` learning frames (0: the reference) the learned bodies are checked against the depth
    images in (:mod:`services.structure.depth_check`): ``count`` spread evenly after the reference."""
    if frames < 2:
        return np.zeros(0, int)
    return np.unique(np.linspace(1, frames - 1, count).round().astype(int))


class TracksError(ValueError):
    """A tracks file or array set that does not follow the contract; the message names the problem."""


@dataclass(frozen=True)
class Tracks3D:
    points: np.ndarray  # (T, N, 3) float32, NaN where not visible
    visible: np.ndarray  # (T, N) bool
    camera: np.ndarray  # (N,) int16, index into camera_ids (-1 unknown)
    uv: np.ndarray  # (T, N, 2) float32
    descriptors: np.ndarray  # (N, 32) uint8
    camera_ids: tuple[str, ...] = ()

    @property
    def frames(self) -> int:
        return int(self.points.shape[0])

    @property
    def count(self) -> int:
        return int(self.points.shape[1])

    @classmethod
    def create(
        cls,
        points: np.ndarray,
        visible: np.ndarray,
        camera: np.ndarray | None = None,
        uv: np.ndarray | None = None,
        descriptors: np.ndarray | None = None,
        camera_ids: tuple[str, ...] = (),
    ) -> Tracks3D:
        """Validated tracks: shapes checked, invisible points set to NaN, visible NaN points made invisible."""
        points = np.asarray(points)
        visible = np.asarray(visible)
        if points.ndim != 3 or points.shape[2] != 3:
            raise TracksError(f"points must be (T, N, 3), got shape {points.shape}")
        T, N = points.shape[:2]
        if T == 0 or N == 0:
            raise TracksError(f"empty tracks: {T} frames, {N} points")
        if visible.shape != (T, N):
            raise TracksError(f"visible must be (T, N) = {(T, N)} like points, got {visible.shape}")
        if visible.dtype != bool:
            raise TracksError(f"visible must be bool, got {visible.dtype}")
        if not np.issubdtype(points.dtype, np.floating):
            raise TracksError(f"points must be floating point, got {points.dtype}")
        points = points.astype(np.float32, copy=True)
        if np.isinf(points).any():
            raise TracksError("points contain infinite values")
        visible = visible & np.isfinite(points).all(-1)
        points[~visible] = np.nan
        camera = np.full(N, -1, np.int16) if camera is None else np.asarray(camera).astype(np.int16)
        if camera.shape != (N,):
            raise TracksError(f"camera must be (N,) = ({N},), got {camera.shape}")
        uv = np.full((T, N, 2), np.nan, np.float32) if uv is None else np.asarray(uv, np.float32)
        if uv.shape != (T, N, 2):
            raise TracksError(f"uv must be (T, N, 2) = {(T, N, 2)}, got {uv.shape}")
        descriptors = np.zeros((N, 32), np.uint8) if descriptors is None else np.asarray(descriptors)
        if descriptors.shape != (N, 32) or descriptors.dtype != np.uint8:
            raise TracksError(
                f"descriptors must be (N, 32) uint8 = ({N}, 32), got {descriptors.shape} {descriptors.dtype}"
            )
        return cls(points, visible, camera, uv, descriptors, tuple(camera_ids))

    def select_frames(self, frames: range) -> Tracks3D:
        if frames.start < 0 or frames.stop > self.frames or len(frames) == 0:
            raise TracksError(f"frame range {frames.start}:{frames.stop} outside the {self.frames} frames")
        s = slice(frames.start, frames.stop)
        return replace(self, points=self.points[s], visible=self.visible[s], uv=self.uv[s])

    def select_tracks(self, keep: np.ndarray) -> Tracks3D:
        return replace(
            self,
            points=self.points[:, keep],
            visible=self.visible[:, keep],
            camera=self.camera[keep],
            uv=self.uv[:, keep],
            descriptors=self.descriptors[keep],
        )


def fuse(parts: list[Tracks3D]) -> Tracks3D:
    """The union of per-camera track sets (the paper's S), camera index kept per track."""
    ids = tuple(i for p in parts for i in p.camera_ids)
    cams = []
    offset = 0
    for p in parts:
        cams.append(np.where(p.camera >= 0, p.camera + offset, -1))
        offset += len(p.camera_ids)
    return Tracks3D(
        points=np.concatenate([p.points for p in parts], axis=1),
        visible=np.concatenate([p.visible for p in parts], axis=1),
        camera=np.concatenate(cams).astype(np.int16),
        uv=np.concatenate([p.uv for p in parts], axis=1),
        descriptors=np.concatenate([p.descriptors for p in parts]),
        camera_ids=ids,
    )


def save_tracks(path: Path, tracks: Tracks3D) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        points=tracks.points,
        visible=tracks.visible,
        camera=tracks.camera,
        uv=tracks.uv,
        descriptors=tracks.descriptors,
        camera_ids=np.array(tracks.camera_ids, dtype=str),
    )
    tmp.replace(path)


def load_tracks(path: Path) -> Tracks3D:
    """Tracks of a ``.npz`` file; raises :class:`TracksError` naming the problem."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            if "points" not in z or "visible" not in z:
                raise TracksError(f"tracks file {path} needs arrays 'points' and 'visible', has {sorted(z.files)}")
            get = {k: z[k] for k in z.files}
    except OSError as exc:
        raise TracksError(f"cannot read tracks file {path}: {exc}") from exc
    except (zipfile.BadZipFile, ValueError, EOFError) as exc:
        raise TracksError(f"tracks file {path} is not a valid .npz: {exc}") from exc
    ids = tuple(str(x) for x in get.get("camera_ids", np.array([], str)))
    return Tracks3D.create(get["points"], get["visible"], get.get("camera"), get.get("uv"), get.get("descriptors"), ids)
