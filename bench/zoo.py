"""The mechanism zoo benchmark (issue 19): every zoo mechanism and the UR5, from images to a held-out estimate.

Each run (mechanism, seed): ``Simulation.prepare`` at that seed (the default rig and excitation), a learning
recording of ``--static`` still frames then ``--frames`` excitation frames (what a learning run of the sim
service publishes), klt tracks with the last still frame as reference (as the tracker service tracks a run),
learning with the still frames' noise (as the structure service learns), then a held-out recording of another
seed in the learning run's rig and scene (``services.demo.held_out_simulation``), its keypoints observed from
the model's reference frame and its joints estimated; all compared with the simulator's ground truth
(:mod:`bench.zoo_verdict`). One row per mechanism: runs exactly right, axis errors, held-out joint errors per
joint type, failures with their reasons, seconds per run. JSON on stdout, a markdown table on stderr.

Run: ``python -m bench.zoo [--only NAMES] [--seeds N] [--frames T] [--width W --height H]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from bench.zoo_verdict import axis_errors as joint_axis_errors
from bench.zoo_verdict import body_links, markdown_table, mechanism_row, problems, true_joints, value_errors
from services.demo import held_out_simulation
from services.estimation.sequence import estimate_sequence, observe_dataset
from services.sim.ground_truth import GroundTruth
from services.sim.recorder import record
from services.sim.scene import zoo_mjcf, zoo_names
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from services.structure.cli import depth_views
from services.structure.depth_check import checked
from services.structure.learn import LearnConfig, learn
from services.structure.model import build_model
from services.structure.model_codec import Model
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset, depth_to_mm
from shared.tracks import Tracks3D

UR5 = "ur5"
HELD_OUT_SEED_OFFSET = 100


def mechanisms() -> list[str]:
    """The zoo's mechanisms, then the built-in UR5."""
    return [*zoo_names(), UR5]


def learning_simulation(
    mjcf: Path | None, seed: int, frames: int, static: int, width: int, height: int, trajectory: str = "multisine"
) -> Simulation:
    """The simulation of a learning run: ``static`` frames at home, then the ``frames`` of the excitation."""
    config = SimConfig(mjcf=mjcf, trajectory=trajectory, seed=seed, frames=frames, width=width, height=height)
    sim = Simulation.prepare(config)
    qpos = np.concatenate([np.repeat(sim.qpos[:1], static, 0), sim.qpos])
    return Simulation(sim.scene, sim.cameras, qpos, sim.config, sim.motions)


def mjcf_of(name: str) -> Path | None:
    """The MJCF of mechanism ``name``: a zoo file, or None for the built-in UR5."""
    return None if name == UR5 else zoo_mjcf(name)


def add_run_arguments(ap: argparse.ArgumentParser, seeds: int) -> None:
    """The options that pick a zoo benchmark's runs (mechanisms, seeds) and shape their learning recordings."""
    ap.add_argument("--only", nargs="*", choices=mechanisms(), default=mechanisms(), metavar="NAME")
    ap.add_argument("--seeds", type=int, default=seeds, help="how many seeds: S..S+N-1")
    ap.add_argument("--first-seed", type=int, default=1, metavar="S", help="the first seed (default 1)")
    ap.add_argument("--frames", type=int, default=150, help="excitation frames of a learning run")
    ap.add_argument("--static", type=int, default=40, help="still frames before the excitation")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)


def record_learning_run(name: str, seed: int, args: argparse.Namespace, out: Path) -> Path:
    """The learning run of mechanism ``name`` (the zoo's, or the UR5) at ``seed``, recorded into ``out`` as
    :func:`add_run_arguments`' ``args`` shape it."""
    return record(learning_simulation(mjcf_of(name), seed, args.frames, args.static, args.width, args.height), out)


def track_links(root: Path, tracks: Tracks3D, ref: int) -> tuple[np.ndarray, list[str]]:
    """The true link (N,) of each track (index into the returned link names, -1 where its reference pixel saw
    nothing), from the ground truth of the dataset at ``root`` in frame ``ref``."""
    gt = GroundTruth.load(root)
    at_ref = GroundTruth(gt.scene, list(gt.cameras.values()), gt.qpos[ref : ref + 1])
    queries = {cid: tracks.uv[ref, tracks.camera == ci] for ci, cid in enumerate(tracks.camera_ids)}
    found = at_ref.point_tracks(queries)
    links = np.full(tracks.count, -1)
    for ci, cid in enumerate(tracks.camera_ids):
        links[tracks.camera == ci] = found[cid].link
    return links, gt.link_names


def learned_model(dataset: Dataset, tracks: Tracks3D, ref: int) -> Model:
    """The model the structure service learns from a learning run's ``tracks`` (the still frames before
    ``ref``, the reference), checked against the run's depth images."""
    cameras = list(dataset.cameras)
    learned = learn(tracks, LearnConfig(), cameras=cameras, static_frames=ref)
    motion = tracks.select_frames(range(ref, tracks.frames))
    learned = checked(learned, motion, depth_views(dataset, range(ref, tracks.frames), motion.frames))
    reference = {c.id: (dataset.rgb(c.id, ref), depth_to_mm(np.nan_to_num(dataset.depth(c.id, ref)))) for c in cameras}
    return build_model(learned, motion, cameras, reference)


def structure_verdict(
    model: Model, truth: dict[str, Any], true_link: np.ndarray, link_names: list[str]
) -> dict[str, Any]:
    """Whether ``model`` is exactly right against the recording's ground truth ``truth`` (its
    ``ground_truth.json``) and its tracks' true links ``true_link`` (N,) (index into ``link_names``), what is
    wrong (:func:`bench.zoo_verdict.problems`) and what it says: the unseen surfaces and its diagnostics' kinds."""
    found = problems(model.doc, model.kinematics.body, true_link, link_names, true_joints(truth))
    kinds = [d["kind"] for d in model.doc["diagnostics"]]
    return {
        "exactly_right": not found,
        "problems": found,
        "unseen_surfaces": kinds.count("unseen_surface"),
        "diagnostics": sorted(set(kinds)),
        "bodies": len(model.doc["bodies"]),
        "links": len(link_names),
    }


def one_run(name: str, seed: int, args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """One run's record (``bench.zoo_verdict.mechanism_row`` reads it)."""
    mjcf = mjcf_of(name)
    root = record_learning_run(name, seed, args, work / "learn")
    dataset, ref = Dataset.open(root), args.static - 1
    doc = json.loads((root / "ground_truth.json").read_text())
    tracks = track_dataset(dataset, TrackConfig(ref_frame=ref))
    model = learned_model(dataset, tracks, ref)
    true_link, link_names = track_links(root, tracks, ref)
    verdict = structure_verdict(model, doc, true_link, link_names)
    labels = model.kinematics.body  # the model's body of each track, -1 unassigned
    joints = true_joints(doc)
    mapping = body_links(labels, true_link, link_names)
    truths = ev.truth_from_ground_truth(doc, frames=range(ref, len(doc["qpos"])))
    held = record(
        held_out_simulation(mjcf, root / "rig.yaml", args.held_out_frames, HELD_OUT_SEED_OFFSET + seed, seed),
        work / "held_out",
    )
    held_ds = Dataset.open(held)
    points, visible = observe_dataset(model, held_ds, range(held_ds.frames))
    positions = estimate_sequence(model, points, visible).positions
    held_truths = ev.truth_from_ground_truth(json.loads((held / "ground_truth.json").read_text()))
    errors = value_errors(model.doc, mapping, held_truths, positions)
    types = {j.name: j.type for j in joints}
    return {
        **{k: verdict[k] for k in ("exactly_right", "problems", "unseen_surfaces", "bodies", "links")},
        "tracks": tracks.count,
        "types": types,
        "axis_error_deg": joint_axis_errors(model.doc, mapping, truths),
        "held_out": {
            j: {
                "type": types[j],
                "median": float(np.nanmedian(e)) if np.isfinite(e).any() else None,
                "p95": float(np.nanpercentile(e, 95)) if np.isfinite(e).any() else None,
                "errors": [float(x) for x in e],
            }
            for j, e in errors.items()
        },
    }


def run_mechanism(name: str, args: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    runs = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        t = time.perf_counter()
        try:
            run = one_run(name, seed, args, tmp / f"{name}-{seed}")
        except Exception as exc:  # a run that fails is a bench result, with its reason
            run = {"exactly_right": False, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0]}"}
        run = {"seed": seed, **run, "wall_s": time.perf_counter() - t}
        why = run.get("error") or "; ".join(run.get("problems", [])) or "exactly right"
        sys.stderr.write(f"  {name} seed {seed}: {why} ({run['wall_s']:.0f} s)\n")
        runs.append(run)
    return runs


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap, seeds=5)
    ap.add_argument("--held-out-frames", type=int, default=60)
    args = ap.parse_args(argv)
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.only:
            runs = run_mechanism(name, args, Path(tmp))
            for r in runs:  # the per-frame errors made the rows; the runs keep their summaries
                for h in r.get("held_out", {}).values():
                    h["frames"] = len(h["errors"])
            rows = mechanism_row(runs)
            for r in runs:
                for h in r.get("held_out", {}).values():
                    del h["errors"]
            results[name] = {**rows, "runs_detail": runs}
    config = {
        k: getattr(args, k) for k in ("seeds", "first_seed", "frames", "static", "held_out_frames", "width", "height")
    }
    print(json.dumps({"benchmark": "zoo", "config": config, "mechanisms": results}, indent=2, default=float))
    sys.stderr.write("\nzoo\n" + markdown_table({n: r for n, r in results.items()}) + "\n")


if __name__ == "__main__":
    main()
