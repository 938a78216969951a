"""Backend ``oracle``: the simulator's ground-truth tracks, optionally degraded on purpose to reproduce an
imperfect tracker: Gaussian pixel noise, Gaussian 3D noise, mismatched segments (for a while a track follows
another point) and dropouts (visible observations reported hidden)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from services.tracker.interface import TrackerError, Tracks2D, check_frames
from services.tracker.queries import describe, gray

if TYPE_CHECKING:  # the simulator (and MuJoCo) only where the oracle is used: it is handed a GroundTruth
    from services.sim.ground_truth import GroundTruth


@dataclass(frozen=True)
class OracleConfig:
    noise_px: float = 0.0
    noise_mm: float = 0.0
    mismatch_share: float = 0.0  # of tracks that get one mismatched segment
    mismatch_frames: int = 10
    dropout: float = 0.0  # probability that a visible observation is reported hidden
    seed: int = 0


class OracleTracker:
    """Ground-truth tracks of one camera of a recorded dataset, over ``frames`` of it."""

    def __init__(
        self, ground_truth: GroundTruth, camera_id: str, frames: range, config: OracleConfig | None = None
    ) -> None:
        if camera_id not in ground_truth.cameras:
            raise TrackerError(f"unknown camera {camera_id!r}")
        self.gt = ground_truth
        self.camera_id = camera_id
        self.frames = frames
        self.config = config or OracleConfig()

    def track(self, frames: np.ndarray, queries: np.ndarray, ref_frame: int = 0) -> Tracks2D:
        frames = check_frames(frames)
        if len(frames) != len(self.frames):
            raise TrackerError(f"got {len(frames)} frames for a range of {len(self.frames)}")
        c = self.config
        rng = np.random.default_rng([c.seed, sum(map(ord, self.camera_id))])
        queries = np.asarray(queries, np.float32).reshape(-1, 2)
        truth = self.gt.point_tracks({self.camera_id: queries}, ref_frame=self.frames.start + ref_frame)[self.camera_id]
        s = slice(self.frames.start, self.frames.stop)
        uv, vis, pts = truth.uv[s].copy(), truth.visible[s].copy(), truth.points[s].copy()
        T, n = vis.shape
        if c.mismatch_share > 0 and n > 1:
            for i in np.flatnonzero(rng.random(n) < c.mismatch_share):
                j = int(rng.integers(n - 1))
                j += int(j >= i)
                start = int(rng.integers(0, max(1, T - c.mismatch_frames)))
                seg = slice(start, start + c.mismatch_frames)
                uv[seg, i], pts[seg, i], vis[seg, i] = uv[seg, j], pts[seg, j], vis[seg, j]
        if c.dropout > 0:
            vis &= rng.random(vis.shape) >= c.dropout
        if c.noise_px > 0:
            uv = uv + rng.normal(0, c.noise_px, uv.shape).astype(np.float32)
        if c.noise_mm > 0:
            pts = pts + rng.normal(0, c.noise_mm / 1000.0, pts.shape).astype(np.float32)
        return Tracks2D(uv=uv, visible=vis, descriptors=describe(gray(frames[ref_frame]), queries), points=pts)
