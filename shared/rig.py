"""Calibrated cameras and ``rig.yaml``: ``cameras: [{id, width, height, K: [9], D: [..], T_world_cam: [16]}]``
(K row-major, OpenCV distortion coefficients, ``T_world_cam`` row-major, OpenCV camera axes)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import yaml

from shared.geometry import check_intrinsics
from shared.messages import CameraInfo, Rig


class RigError(ValueError):
    """A rig file or camera description that cannot be used; the message names the problem."""


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera. ``K``: (3, 3); ``D``: (k,) OpenCV distortion; ``T_world_cam``: (4, 4)."""

    id: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    T_world_cam: np.ndarray

    @classmethod
    def create(cls, id: str, width: int, height: int, K: Any, T_world_cam: Any, D: Any = ()) -> Camera:
        """A validated camera; raises :class:`RigError` naming the camera and the problem."""
        try:
            if not id or "/" in id:
                raise ValueError(f"invalid camera id {id!r}")
            if int(width) <= 0 or int(height) <= 0:
                raise ValueError(f"image size must be positive, got {width}x{height}")
            Kc = check_intrinsics(K)
            T = np.asarray(T_world_cam, dtype=float)
            if T.shape == (16,):
                T = T.reshape(4, 4)
            if T.shape != (4, 4):
                raise ValueError(f"T_world_cam must be 4x4 (or 16 numbers), got shape {T.shape}")
            R = T[:3, :3]
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
                raise ValueError("T_world_cam rotation is not a proper rotation matrix")
            if not np.allclose(T[3], [0, 0, 0, 1]):
                raise ValueError("T_world_cam last row must be [0, 0, 0, 1]")
            Dc = np.asarray(D, dtype=float).reshape(-1)
        except (ValueError, TypeError) as exc:
            raise RigError(f"camera {id!r}: {exc}") from exc
        return cls(str(id), int(width), int(height), Kc, Dc, T)

    def to_info(self) -> CameraInfo:
        return CameraInfo(
            id=self.id,
            width=self.width,
            height=self.height,
            K=[float(x) for x in self.K.reshape(-1)],
            D=[float(x) for x in self.D],
            T_world_cam=[float(x) for x in self.T_world_cam.reshape(-1)],
        )

    @classmethod
    def from_info(cls, info: CameraInfo) -> Camera:
        return cls.create(info.id, info.width, info.height, info.K, info.T_world_cam, info.D)


def rig_message(cameras: Sequence[Camera]) -> Rig:
    return Rig(cameras=[c.to_info() for c in cameras])


def cameras_from_dicts(entries: Any) -> list[Camera]:
    """Cameras from the parsed ``cameras`` list of a rig file (or a model's ``cameras``)."""
    if not isinstance(entries, list) or not entries:
        raise RigError("rig must list at least one camera under 'cameras'")
    cams = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise RigError(f"camera #{i}: expected a mapping, got {type(e).__name__}")
        missing = {"id", "width", "height", "K", "T_world_cam"} - set(e)
        if missing:
            raise RigError(f"camera #{i}: missing {', '.join(sorted(missing))}")
        cams.append(Camera.create(str(e["id"]), e["width"], e["height"], e["K"], e["T_world_cam"], e.get("D", ())))
    ids = [c.id for c in cams]
    if len(set(ids)) != len(ids):
        raise RigError(f"duplicate camera ids in {ids}")
    return cams


def camera_dicts(cameras: Sequence[Camera]) -> list[dict[str, Any]]:
    """The cameras as ``rig.yaml`` (and a model's ``cameras``) lists them: their :meth:`Camera.to_info` as dicts."""
    return [msgspec.structs.asdict(c.to_info()) for c in cameras]


def load_rig(path: Path) -> list[Camera]:
    """Cameras of a ``rig.yaml``; raises :class:`RigError` naming the file and the problem."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise RigError(f"cannot read rig file {path}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise RigError(f"rig file {path} is not valid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise RigError(f"rig file {path}: expected a mapping with 'cameras'")
    try:
        return cameras_from_dicts(doc.get("cameras"))
    except RigError as exc:
        raise RigError(f"rig file {path}: {exc}") from exc


def save_rig(path: Path, cameras: Sequence[Camera]) -> None:
    Path(path).write_text(yaml.safe_dump({"cameras": camera_dicts(cameras)}, sort_keys=False))
