"""The ``cotracker3`` tracker backend: :class:`~services.tracker.interface.Tracker` over the CoTracker3 offline
predictor (:class:`~services.tracker.cotracker3.predictor.Predictor`), on CUDA when there is a device, else on
the CPU.

A sequence longer than ``chunk_frames`` is tracked in overlapping chunks, so that memory stays bounded: first
the chunk around the reference frame (tracked both ways from it), then chunks away from it, each overlapping the
last by ``overlap`` frames. A point is queried again in the next chunk at the frame of the overlap it was last
seen in (nearest the new frames), from where it was tracked, and its track goes on from there; a point seen in
none of the overlap's frames is lost for the rest of the sequence (NaN, not visible)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from services.tracker.cotracker3.checkpoint import load_model
from services.tracker.cotracker3.predictor import Predictor
from services.tracker.interface import TrackerError, Tracks2D, check_frames
from services.tracker.queries import describe, gray


@dataclass(frozen=True)
class CoTrackerConfig:
    chunk_frames: int = 60  # frames per pass of the model (the offline checkpoints' window length)
    overlap: int = 8  # frames shared by consecutive chunks
    device: str | None = None  # None: "cuda" when available, else "cpu"

    def __post_init__(self) -> None:
        if not 1 <= self.overlap < self.chunk_frames // 2:
            raise ValueError(f"overlap must lie in [1, chunk_frames / 2), got {self.overlap} of {self.chunk_frames}")


def default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


@functools.lru_cache(maxsize=2)
def _cached_model(path: str, stamp: tuple[int, int], device: str) -> Predictor:
    """The predictor of the checkpoint ``path`` on ``device``; ``stamp`` (mtime ns, size) renews it on change."""
    return Predictor(load_model(Path(path)).to(device))


class CoTrackerTracker:
    """See the module docstring. ``predictor``'s model must already be on ``config.device``."""

    def __init__(self, predictor: Predictor, config: CoTrackerConfig | None = None) -> None:
        self.predictor = predictor
        self.config = config or CoTrackerConfig()
        self.device = self.config.device or default_device()

    @classmethod
    def from_checkpoint(cls, path: Path, config: CoTrackerConfig | None = None) -> CoTrackerTracker:
        """The tracker of the checkpoint file ``path`` (loaded once per process and device while unchanged)."""
        config = config or CoTrackerConfig()
        device = config.device or default_device()
        path = Path(path).resolve()
        try:
            st = path.stat()
        except OSError as exc:
            raise TrackerError(
                f"checkpoint {path} not found (weights are never downloaded: give a local file)"
            ) from exc
        return cls(_cached_model(str(path), (st.st_mtime_ns, st.st_size), device), config)

    def track(self, frames: np.ndarray, queries: np.ndarray, ref_frame: int = 0) -> Tracks2D:
        frames = check_frames(frames)
        queries = np.asarray(queries, np.float32).reshape(-1, 2)
        T, N = len(frames), len(queries)
        if not 0 <= ref_frame < T:
            raise TrackerError(f"reference frame {ref_frame} outside the {T} frames")
        if N == 0:
            raise TrackerError("no query points to track")
        L, K = self.config.chunk_frames, self.config.overlap
        uv = np.full((T, N, 2), np.nan, np.float32)
        vis = np.zeros((T, N), bool)
        lo = min(max(ref_frame - L // 2, 0), max(T - L, 0))
        hi = min(lo + L, T)
        uv[lo:hi], vis[lo:hi] = self._pass(frames[lo:hi], np.full(N, ref_frame - lo), queries, both_ways=True)
        while hi < T:  # away from the reference frame, forwards
            start, end = hi - K, min(hi - K + L, T)
            last = _last_seen(vis[start:hi])
            alive = np.flatnonzero(last >= 0)
            if len(alive) == 0:
                break
            at = start + last[alive]
            tr, vi = self._pass(frames[start:end], at - start, uv[at, alive])
            _write(uv, vis, start, alive, tr, vi, np.arange(start, end)[:, None] > at)
            hi = end
        while lo > 0:  # ... and backwards, on the reversed chunks
            start, end = max(lo + K - L, 0), lo + K
            first = _last_seen(vis[lo:end][::-1])
            alive = np.flatnonzero(first >= 0)
            if len(alive) == 0:
                break
            at = end - 1 - first[alive]
            tr, vi = self._pass(frames[start:end][::-1], end - 1 - at, uv[at, alive])
            _write(uv, vis, start, alive, tr[::-1], vi[::-1], np.arange(start, end)[:, None] < at)
            lo = start
        return Tracks2D(uv, vis, describe(gray(frames[ref_frame]), queries))

    def _pass(
        self, clip: np.ndarray, t: np.ndarray, xy: np.ndarray, both_ways: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """One pass of the predictor over ``clip`` (K, H, W, 3) uint8 for points queried at ``xy`` (M, 2) px in its
        frames ``t`` (M,): tracks (K, M, 2) px and visibility (K, M). ``both_ways``: also before the query frames."""
        video = torch.from_numpy(np.ascontiguousarray(clip)).to(self.device).permute(0, 3, 1, 2)[None].float()
        q = torch.from_numpy(np.concatenate([t[:, None], xy], axis=1).astype(np.float32))[None].to(self.device)
        tracks, visible = self.predictor(video, q, backward_tracking=both_ways and bool((t > 0).any()))
        return tracks[0].cpu().numpy(), visible[0].cpu().numpy()


def _write(
    uv: np.ndarray, vis: np.ndarray, start: int, points: np.ndarray, tr: np.ndarray, vi: np.ndarray, keep: np.ndarray
) -> None:
    """``tr`` (K, M, 2), ``vi`` (K, M) of ``points`` (M,) into frames ``start``.. of ``uv``, ``vis`` where ``keep``."""
    rows, cols = np.nonzero(keep)
    uv[start + rows, points[cols]] = tr[rows, cols]
    vis[start + rows, points[cols]] = vi[rows, cols]


def _last_seen(vis: np.ndarray) -> np.ndarray:
    """(N,) index of the last frame of ``vis`` (K, N) each point is visible in, -1 where none."""
    K = len(vis)
    flipped = vis[::-1]
    return np.where(flipped.any(0), K - 1 - flipped.argmax(0), -1)
