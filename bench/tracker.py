"""Tracker benchmark: the default UR5 multisine scene (120 frames, 3 cameras, 640x480, default depth noise).
Prints, for the tracks the pipeline makes (the ``klt`` backend, then the depth-aided completion), TAP-Vid
<delta^x_avg>, AJ and OA, median 2D error, the share of visible observations off by > 4 px, 3D error and tracks
per link visible in >= 80% of the frames; the same 2D figures for ``klt`` alone (``klt_only_*``); and frames per
second per camera, of the 2D tracking alone and with the completion (once the kernels are loaded: a process pays
that once). Beside the tracks per link, the same count for the ground-truth tracks of the same queries, lifted
the same way (``tracks_3d_truth_*``): what the rig and the queries let a perfect tracker reach.
``--tracker cotracker3 --checkpoint PATH`` measures that backend in place of ``klt`` (``cotracker3_only_*``).
Run: ``python -m bench.tracker [--frames 120] [--points 600] [--tracker klt|cotracker3 --checkpoint PATH]``."""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from bench.report import emit
from services.sim.ground_truth import GroundTruth, PointTracks
from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.tracker import metrics
from services.tracker.complete import complete
from services.tracker.interface import Tracker, TrackerError, Tracks2D
from services.tracker.klt import KltTracker
from services.tracker.lift import LiftConfig, lift_camera, moving_query_mask, query_mask
from services.tracker.queries import select_queries
from shared.dataset import Dataset


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--points", type=int, default=600)
    ap.add_argument("--dataset", type=Path, help="an existing recording instead of a fresh one")
    ap.add_argument("--tracker", choices=("klt", "cotracker3"), default="klt")
    ap.add_argument("--checkpoint", type=Path, help="the cotracker3 weights (a CoTracker3 .pth file)")
    args = ap.parse_args()
    try:
        backend = _backend(args.tracker, args.checkpoint)  # cotracker3 without a checkpoint: refused before recording
    except TrackerError as exc:
        ap.error(str(exc))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.dataset or record(Simulation.prepare(SimConfig(frames=args.frames, seed=1)), Path(tmp) / "ds")
        ds, gt = Dataset.open(root), GroundTruth.load(root)
        per_cam, fps, fps_completed = [], [], []
        links, reachable = {n: 0 for n in gt.link_names}, {n: 0 for n in gt.link_names}
        for cam in ds.cameras:
            rgb, depth = ds.load_camera(cam.id, range(ds.frames))
            lift = LiftConfig()
            masks = {"mask": query_mask(depth[0], lift), "moving_mask": moving_query_mask(depth[0], lift)}
            queries, _ = select_queries(rgb, args.points, depth=depth, **masks)
            # warm: the first call loads the compiled kernels (about 0.25 s)
            complete(backend().track(rgb[:2], queries), rgb[:2], depth[:2], cam.K)
            t = time.perf_counter()
            klt = backend().track(rgb, queries)
            fps.append(ds.frames / (time.perf_counter() - t))
            t2d = complete(klt, rgb, depth, cam.K)
            fps_completed.append(ds.frames / (time.perf_counter() - t))
            truth = gt.point_tracks({cam.id: queries})[cam.id]
            m = _metrics_2d(t2d, truth, cam.width, cam.height)
            m.update({f"{args.tracker}_only_{k}": v for k, v in _metrics_2d(klt, truth, cam.width, cam.height).items()})
            t3d = lift_camera(cam, t2d.uv, t2d.visible, depth, t2d.descriptors, LiftConfig())
            m.update(metrics.errors_3d(t3d.points, t3d.visible, truth.points, truth.visible))
            per_cam.append(m)
            perfect = lift_camera(cam, truth.uv, truth.visible, depth, t2d.descriptors, LiftConfig())
            for counts, lifted in ((links, t3d), (reachable, perfect)):
                for name, count in metrics.tracks_per_link(truth.link, lifted.visible, gt.link_names).items():
                    counts[name] += count
    results: dict[str, object] = {k: float(np.mean([m[k] for m in per_cam])) for k in per_cam[0]}
    results["fps_per_camera_median"] = float(np.median(fps))
    results["fps_per_camera_with_completion_median"] = float(np.median(fps_completed))
    results["queries_per_camera"] = args.points
    results.update({f"tracks_3d_{k}": v for k, v in links.items()})
    results.update({f"tracks_3d_truth_{k}": v for k, v in reachable.items()})
    emit(f"tracker_{args.tracker}", results)


def _backend(name: str, checkpoint: Path | None) -> Callable[[], Tracker]:
    """A factory of the 2D tracker ``name``; for cotracker3, its checkpoint is loaded once, here."""
    if name == "klt":
        return KltTracker
    from services.tracker.pipeline import TrackConfig, make_tracker

    tracker = make_tracker(TrackConfig(backend=name, checkpoint=checkpoint), None, None, range(0))  # type: ignore[arg-type]
    return lambda: tracker


def _metrics_2d(tracks: Tracks2D, truth: PointTracks, width: int, height: int) -> dict[str, float]:
    m = metrics.tapvid(tracks.uv, tracks.visible, truth.uv, truth.visible, (width, height))
    m.update(metrics.pixel_errors(tracks.uv, tracks.visible, truth.uv, truth.visible))
    return m


if __name__ == "__main__":
    main()
