"""The dataset directory of the contracts, read and written in one place.

``DIR/rig.yaml``, ``DIR/<camera_id>/rgb/000000.png`` (8-bit RGB), ``DIR/<camera_id>/depth/000000.png`` (16-bit
millimetres, 0 = invalid), and for simulated data ``DIR/scene.xml`` and ``DIR/ground_truth.json``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from shared.rig import Camera, RigError, load_rig

DEPTH_SCALE = 1000.0  # PNG units per metre
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"  # the first 8 bytes of every PNG file


class DatasetError(ValueError):
    """A dataset that cannot be read as the contracts describe; the message names the problem."""


def frame_name(k: int) -> str:
    return f"{k:06d}.png"


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres -> uint16 millimetres, invalid (0, NaN, out of range) -> 0."""
    mm = np.nan_to_num(np.asarray(depth_m, dtype=np.float64) * DEPTH_SCALE, nan=0.0)
    mm = np.rint(mm)
    mm[(mm < 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def depth_from_mm(depth_mm: np.ndarray) -> np.ndarray:
    """uint16 millimetres -> float32 metres with NaN where invalid (0)."""
    d = depth_mm.astype(np.float32) / np.float32(DEPTH_SCALE)
    d[depth_mm == 0] = np.nan
    return d


def _png(compression: int) -> list[int]:
    """PNG writing parameters: zlib level ``compression`` and one row filter (Sub) instead of libpng's adaptive
    choice among all five, which costs about twice the time for files of about the same size."""
    return [cv2.IMWRITE_PNG_COMPRESSION, compression, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]


def write_rgb(path: Path, rgb: np.ndarray, compression: int = 1) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), _png(compression))


def write_depth(path: Path, depth_mm: np.ndarray, compression: int = 1) -> None:
    """A 16-bit PNG of millimetres."""
    cv2.imwrite(str(path), depth_mm, _png(compression))


def read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DatasetError(f"cannot read image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_mm(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"cannot read depth image {path}")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DatasetError(f"depth image {path} must be single-channel 16-bit, got {img.dtype} {img.shape}")
    return img


@dataclass(frozen=True)
class Dataset:
    """A dataset directory: its cameras and the number of frames every camera has."""

    root: Path
    cameras: tuple[Camera, ...]
    frames: int

    @classmethod
    def open(cls, root: Path) -> Dataset:
        root = Path(root)
        if not root.is_dir():
            raise DatasetError(f"dataset {root} is not a directory")
        try:
            cameras = tuple(load_rig(root / "rig.yaml"))
        except RigError as exc:
            raise DatasetError(str(exc)) from exc
        counts = []
        for cam in cameras:
            rgb = sorted((root / cam.id / "rgb").glob("*.png"))
            depth = sorted((root / cam.id / "depth").glob("*.png"))
            if len(rgb) != len(depth):
                raise DatasetError(f"camera {cam.id}: {len(rgb)} RGB frames but {len(depth)} depth frames")
            counts.append(len(rgb))
        if len(set(counts)) != 1:
            raise DatasetError(
                f"cameras have different frame counts: {dict(zip([c.id for c in cameras], counts, strict=False))}"
            )
        if counts[0] == 0:
            raise DatasetError(f"dataset {root} has no frames")
        return cls(root, cameras, counts[0])

    def frame_range(self, frames: tuple[int, int | None] | None) -> range:
        start, stop = frames or (0, None)
        stop = self.frames if stop is None else stop
        if start >= self.frames or stop > self.frames:
            raise DatasetError(f"frame range {start}:{stop} outside the dataset's {self.frames} frames")
        return range(start, stop)

    def camera(self, camera_id: str) -> Camera:
        for c in self.cameras:
            if c.id == camera_id:
                return c
        raise DatasetError(f"unknown camera {camera_id!r}; the dataset has {[c.id for c in self.cameras]}")

    def rgb(self, camera_id: str, k: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of frame k."""
        return read_rgb(self.root / camera_id / "rgb" / frame_name(k))

    def depth(self, camera_id: str, k: int) -> np.ndarray:
        """(H, W) float32 metres, NaN where invalid."""
        return depth_from_mm(read_depth_mm(self.root / camera_id / "depth" / frame_name(k)))

    def depth_mm(self, frames: Sequence[int]) -> np.ndarray:
        """(C, K, H, W) uint16 millimetres (0 where invalid) of every camera, in ``cameras`` order, in ``frames``."""
        return np.stack(
            [
                np.stack([read_depth_mm(self.root / c.id / "depth" / frame_name(k)) for k in frames])
                for c in self.cameras
            ]
        )

    def load_camera(self, camera_id: str, frames: range) -> tuple[np.ndarray, np.ndarray]:
        """RGB (T, H, W, 3) uint8 and depth (T, H, W) float32 metres of one camera."""
        cam = self.camera(camera_id)
        rgb = np.stack([self.rgb(camera_id, k) for k in frames])
        depth = np.stack([self.depth(camera_id, k) for k in frames])
        if rgb.shape[1:3] != depth.shape[1:3]:
            raise DatasetError(f"camera {camera_id}: RGB {rgb.shape[1:3]} and depth {depth.shape[1:3]} differ in size")
        if rgb.shape[1:3] != (cam.height, cam.width):
            raise DatasetError(
                f"camera {camera_id}: images are {rgb.shape[2]}x{rgb.shape[1]}, rig says {cam.width}x{cam.height}"
            )
        return rgb, depth
