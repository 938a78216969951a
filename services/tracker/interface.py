"""The one tracker interface. A backend takes the frames of one camera and query pixels in the reference frame
and returns 2D tracks with visibility; backends are looked up by name and imported lazily."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class TrackerError(ValueError):
    """Input a tracker cannot work with (empty sequence, wrong shapes, no features); names the problem."""


@dataclass(frozen=True)
class Tracks2D:
    """``uv``: (T, N, 2) float32 pixels (NaN where unknown); ``visible``: (T, N) bool; ``descriptors``: (N, 32)
    uint8 ORB descriptors of the queries in the reference frame; ``points``: (T, N, 3) world metres where the
    backend knows them without depth (the oracle), else None (the pipeline lifts ``uv`` with the depth)."""

    uv: np.ndarray
    visible: np.ndarray
    descriptors: np.ndarray
    points: np.ndarray | None = None


class Tracker(Protocol):
    def track(self, frames: np.ndarray, queries: np.ndarray, ref_frame: int = 0) -> Tracks2D:
        """Track ``queries`` (N, 2) pixels of frame ``ref_frame`` through ``frames`` (T, H, W, 3) uint8."""
        ...


def check_frames(frames: np.ndarray) -> np.ndarray:
    """``frames`` as (T, H, W, 3) uint8, or :class:`TrackerError` naming what is wrong."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise TrackerError(f"frames must be (T, H, W, 3), got shape {frames.shape}")
    if frames.shape[0] == 0:
        raise TrackerError("empty sequence: no frames to track")
    if frames.dtype != np.uint8:
        raise TrackerError(f"frames must be uint8, got {frames.dtype}")
    if min(frames.shape[1:3]) < 16:
        raise TrackerError(f"frames of {frames.shape[2]}x{frames.shape[1]} are too small to track")
    return frames
