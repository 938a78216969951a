"""Tracking a dataset: per camera, queries in the reference frame, 2D tracks with the chosen backend, completed
with depth (:mod:`services.tracker.complete`), lifted to 3D; then the fusion of all cameras into one track set."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.tracker.complete import CompletionConfig, complete
from services.tracker.interface import Tracker, TrackerError
from services.tracker.lift import LiftConfig, describe_depth, lift_camera, moving_query_mask, query_mask
from services.tracker.queries import select_queries
from shared.dataset import Dataset
from shared.rig import Camera
from shared.tracks import Tracks3D, fuse

BACKENDS = ("klt", "oracle", "cotracker3")


@dataclass(frozen=True)
class TrackConfig:
    backend: str = "klt"
    points_per_camera: int = 600
    ref_frame: int = 0
    lift: LiftConfig = field(default_factory=LiftConfig)
    oracle_noise_mm: float = 0.0
    # None: the backend's tracks as they are, without the depth-aided completion
    completion: CompletionConfig | None = field(default_factory=CompletionConfig)
    checkpoint: Path | None = None  # the cotracker3 backend's weights (an official CoTracker3 .pth file)


def make_tracker(config: TrackConfig, dataset: Dataset, camera: Camera, frames: range) -> Tracker:
    """The backend named in ``config`` for one camera (imported lazily)."""
    if config.backend == "klt":
        from services.tracker.klt import KltTracker

        return KltTracker()
    if config.backend == "oracle":
        from services.sim.ground_truth import GroundTruth
        from services.tracker.oracle import OracleConfig, OracleTracker

        if not (dataset.root / "ground_truth.json").exists():
            raise TrackerError(f"the oracle tracker needs a simulated dataset; {dataset.root} has no ground_truth.json")
        return OracleTracker(
            GroundTruth.load(dataset.root), camera.id, frames, OracleConfig(noise_mm=config.oracle_noise_mm)
        )
    if config.backend == "cotracker3":
        return _cotracker3(config.checkpoint)
    raise TrackerError(f"unknown tracker {config.backend!r}; choose one of {', '.join(BACKENDS)}")


def _cotracker3(checkpoint: Path | None) -> Tracker:
    """The ``cotracker3`` backend of the checkpoint file (torch and the model are loaded only here)."""
    if checkpoint is None:
        raise TrackerError(
            "the cotracker3 tracker needs its weights: give --checkpoint PATH (TRACKER_CHECKPOINT for the tracker "
            "service), an official CoTracker3 checkpoint such as scaled_offline.pth; weights are never downloaded"
        )
    try:
        from services.tracker.cotracker3.backend import CoTrackerTracker
    except ModuleNotFoundError as exc:
        if exc.name != "torch":
            raise
        raise TrackerError(
            "the cotracker3 tracker needs torch, which is not installed: pip install '.[cotracker]'"
        ) from exc
    return CoTrackerTracker.from_checkpoint(checkpoint)


def track_camera(rgb: np.ndarray, depth: np.ndarray, camera: Camera, tracker: Tracker, config: TrackConfig) -> Tracks3D:
    """3D tracks of one camera's sequence. ``rgb``: (T, H, W, 3) uint8; ``depth``: (T, H, W) metres."""
    if rgb.shape[:3] != depth.shape:
        raise TrackerError(
            f"camera {camera.id}: RGB {rgb.shape[1:3]} and depth {depth.shape[1:]} differ in size or length"
        )
    ref_depth = depth[config.ref_frame]
    try:
        queries, _ = select_queries(
            rgb,
            config.points_per_camera,
            config.ref_frame,
            mask=query_mask(ref_depth, config.lift),
            depth=depth,
            moving_mask=moving_query_mask(ref_depth, config.lift),
        )
    except TrackerError as exc:  # no corner where depth can be lifted: say what the depth was like
        raise TrackerError(
            f"camera {camera.id}: {exc} in frame {config.ref_frame}: {describe_depth(ref_depth, config.lift)}"
        ) from exc
    t2d = tracker.track(rgb, queries, config.ref_frame)
    if t2d.points is not None:
        return Tracks3D.create(t2d.points, t2d.visible, np.zeros(len(queries)), t2d.uv, t2d.descriptors, (camera.id,))
    if config.completion is not None:
        t2d = complete(t2d, rgb, depth, camera.K, config.ref_frame, config.completion)
    return lift_camera(camera, t2d.uv, t2d.visible, depth, t2d.descriptors, config.lift, config.ref_frame)


def track_dataset(
    dataset: Dataset,
    config: TrackConfig,
    frames: range | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int | None = None,
) -> Tracks3D:
    """The fused 3D tracks of every camera of ``dataset`` over ``frames`` (default: all). Cameras are tracked in
    ``workers`` threads at once (default: one per core, up to one per camera; one for the ``cotracker3`` backend,
    whose torch already uses every core): the backends, OpenCV and the numba kernels leave the GIL, and each
    camera's tracks are what it gives alone. Each thread holds its camera's frames."""
    frames = frames or range(dataset.frames)
    cameras = dataset.cameras
    if workers is None:
        workers = 1 if config.backend == "cotracker3" else min(len(cameras), os.cpu_count() or 1)

    def one(cam: Camera) -> Tracks3D:
        rgb, depth = dataset.load_camera(cam.id, frames)
        return track_camera(rgb, depth, cam, make_tracker(config, dataset, cam, frames), config)

    with ThreadPoolExecutor(max(workers, 1)) as pool:
        jobs = [pool.submit(one, cam) for cam in cameras]
        for done, _ in enumerate(as_completed(jobs), 1):
            if progress:
                progress(done, len(cameras))
        return fuse([job.result() for job in jobs])
