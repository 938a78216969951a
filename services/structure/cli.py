"""``obik learn`` and ``obik estimate``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from services.errors import CliError
from services.structure import export as ex
from services.structure.depth_check import DepthViews, checked
from services.structure.evaluate import truth_arrays, truth_from_ground_truth
from services.structure.learn import LearnConfig
from services.structure.learn import learn as learn_tracks
from services.structure.model import build_model, figures_arrays
from services.structure.model_codec import Model
from services.structure.store import ModelStore
from shared.codec import json_number
from shared.dataset import Dataset, depth_to_mm
from shared.progress import Progress
from shared.rig import Camera, cameras_from_dicts
from shared.tracks import Tracks3D, depth_check_frames, load_tracks


def _tracks_of(
    path: Path, args: argparse.Namespace, frames: tuple[int, int | None] | None
) -> tuple[Tracks3D, list[Camera], Dataset | None]:
    """Tracks of a tracks file or (tracked now, with ``args``' tracker) of a dataset directory."""
    if path.suffix == ".npz":
        tracks = load_tracks(path)
        if frames:
            tracks = tracks.select_frames(range(frames[0], frames[1] or tracks.frames))
        return tracks, [], None
    from services.tracker.pipeline import TrackConfig, track_dataset  # the tracker's imports only where it tracks

    tracker = TrackConfig(backend=args.tracker, checkpoint=args.checkpoint)
    dataset = Dataset.open(path)
    with Progress(f"tracking {path.name}", sys.stderr) as bar:
        tracks = track_dataset(dataset, tracker, dataset.frame_range(frames), bar.update)
    return tracks, list(dataset.cameras), dataset


def learn(args: argparse.Namespace) -> int:
    if (args.dataset is None) == (args.tracks is None):
        raise CliError("give either a DATASET or --tracks TRACKS.npz")
    if not 0 < args.gamma <= 1:
        raise CliError(f"--gamma must lie in (0, 1], got {args.gamma}")
    try:
        tracks, cameras, dataset = _tracks_of(args.tracks or args.dataset, args, args.frames)
        static = _tracks_of(args.static, args, None)[0] if args.static else None
        config = LearnConfig(clustering=args.clustering, gamma=args.gamma)
        learned = learn_tracks(tracks, config, static, cameras)
        reference = None
        if dataset is not None:
            learned = checked(
                learned,
                tracks,
                depth_views(dataset, dataset.frame_range(args.frames), tracks.frames, config.reference_frame),
            )
            k = dataset.frame_range(args.frames).start + config.reference_frame
            reference = {
                c.id: (dataset.rgb(c.id, k), depth_to_mm(np.nan_to_num(dataset.depth(c.id, k)))) for c in cameras
            }
        store, figures = ModelStore(args.out), figures_arrays(learned)
        if dataset is not None:
            figures |= _ground_truth(dataset, dataset.frame_range(args.frames), config.reference_frame)
        model = store.save(build_model(learned, tracks, cameras, reference), figures)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(json.dumps(_summary(model.doc), indent=2))
    _write_report(store, model, figures)
    return 0


def depth_views(dataset: Dataset, frames: range, count: int, reference: int = 0) -> DepthViews:
    """What the depth check needs of the first ``count`` of the learning ``frames`` of ``dataset``, the
    ``reference``-th the reference."""
    checked_frames = depth_check_frames(count)
    return DepthViews.from_mm(
        dataset.cameras,
        dataset.depth_mm([frames[reference]])[:, 0],
        checked_frames.tolist(),
        dataset.depth_mm([frames[int(k)] for k in checked_frames]),
    )


def _ground_truth(dataset: Dataset, frames: range, reference_frame: int) -> dict[str, np.ndarray]:
    """The simulator's joint values over the learning ``frames`` (relative to the reference frame), for the
    report; nothing where the dataset was not simulated."""
    path = dataset.root / "ground_truth.json"
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text())
        return truth_arrays(truth_from_ground_truth(doc, reference_frame, frames))
    except (OSError, ValueError, KeyError, IndexError) as exc:
        sys.stderr.write(f"ground truth not used in the report: {path} is unreadable ({exc})\n")
        return {}


def _write_report(store: ModelStore, model: Model, figures: Mapping[str, np.ndarray]) -> None:
    from services.structure import report

    try:
        page = store.write_report(report.build(model, figures))
    except OSError as exc:
        raise CliError(f"cannot write the report under {store.root}: {exc.strerror}") from exc
    sys.stderr.write(f"report: {page}\n")


def report(args: argparse.Namespace) -> int:
    """``obik report --model DIR``: the model's report rebuilt under ``DIR/report/``."""
    store = ModelStore(args.model)
    try:
        model = store.load()
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    _write_report(store, model, store.figures(model))
    return 0


def _summary(doc: dict) -> dict:
    """What ``obik learn`` prints: the structure, and what the learn could not see (``diagnostics``)."""
    return {k: doc[k] for k in ("version", "bodies", "chain", "clustering")} | {
        "joints": [
            {k: j[k] for k in ("name", "type", "parent", "child", "axis", "point", "range")} for j in doc["joints"]
        ],
        "unconnected_bodies": doc.get("unconnected_bodies", []),
        "diagnostics": doc.get("diagnostics", []),
    }


def estimate(args: argparse.Namespace) -> int:
    from services.estimation.sequence import estimate_sequence, observe_dataset  # the tracker's imports, here only

    if (args.dataset is None) == (args.tracks is None):
        raise CliError("give either a DATASET or --tracks TRACKS.npz")
    try:
        model = ModelStore(args.model).load()
        if args.tracks is not None:
            tracks = load_tracks(args.tracks)
            frames = range(tracks.frames) if not args.frames else range(args.frames[0], args.frames[1] or tracks.frames)
            tracks = tracks.select_frames(frames)
            points, visible = tracks.points, tracks.visible
        else:
            dataset = Dataset.open(args.dataset)
            frames = dataset.frame_range(args.frames)
            cameras_from_dicts(model.doc["cameras"])  # the model's rig must be readable
            points, visible = observe_dataset(model, dataset, frames)
        estimates = estimate_sequence(model, points, visible)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    out = {
        "model_version": model.version,
        "joint_names": model.joint_names,
        "frames": list(frames),
        "positions": [[json_number(v) for v in row] for row in estimates.positions],
        "residual_mm": [json_number(v) for v in estimates.residual_mm],
    }
    print(json.dumps(out))
    return 0


def export(args: argparse.Namespace) -> int:
    """``obik export``: the model as URDF (its meshes beside it, ``<stem>_body_<id>.stl``) or as MJCF (meshes
    inline)."""
    prefix = f"{args.out.stem}_"
    try:
        exported = ex.export(ModelStore(args.model).load())
        text = ex.to_urdf(exported, prefix) if args.format == "urdf" else ex.to_mjcf(exported)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    files = {args.out: text.encode()}
    if args.format == "urdf":
        files |= {args.out.parent / name: data for name, data in ex.meshes(exported, prefix).items()}
    try:
        for path, data in files.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
    except OSError as exc:
        raise CliError(f"cannot write {exc.filename}: {exc.strerror}") from exc
    joints = ", ".join(f"{j.name} ({j.type})" for j in exported.joints) or "no joints"
    sys.stderr.write(f"wrote {args.out}: {len(exported.links)} links, {joints}\n")
    if exported.left_out:
        sys.stderr.write(f"left out bodies {exported.left_out}: not connected to the chain\n")
    return 0
