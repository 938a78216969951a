"""Structure-learning benchmarks (the acceptance figures of the structure issue).

Sections (``--only`` picks some): ``paper`` (UR5 single:shoulder_lift, 100 frames, klt: clusters per gamma for
quasi-cliques vs complete linkage, the joint found), ``arm`` (UR5 multisine, 150 frames, klt: bodies, joints,
chain, axis errors, and joint errors on a held-out recording), ``anchor`` (oracle tracks with 1 mm noise),
``prismatic`` (a gantry), ``speed`` (N = 3000 tracks, T = 200 frames). Run: ``python -m bench.structure``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from bench.report import emit
from bench.scaling import child
from services.estimation.sequence import estimate_sequence, observe_dataset
from services.sim.ground_truth import GroundTruth
from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from services.structure.learn import LearnConfig, learn
from services.structure.model import build_model
from services.structure.model_codec import reference_pngs
from services.structure.store import ModelStore
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset, depth_to_mm
from shared.tracks import Tracks3D

FIXTURES = Path(__file__).parents[1] / "tests" / "fixtures"


def true_links(gt: GroundTruth, tracks: Tracks3D) -> np.ndarray:
    links = np.full(tracks.count, -1)
    for ci, cid in enumerate(tracks.camera_ids):
        sel = np.flatnonzero(tracks.camera == ci)
        links[sel] = gt.point_tracks({cid: tracks.uv[0, sel]})[cid].link
    return links


def evaluate(root: Path, tracks: Tracks3D, config: LearnConfig) -> tuple[dict[str, Any], Any, Any]:
    gt = GroundTruth.load(root)
    doc = json.loads((root / "ground_truth.json").read_text())
    learned = learn(tracks, config, cameras=list(Dataset.open(root).cameras))
    model = build_model(learned, tracks, list(Dataset.open(root).cameras))
    links = true_links(gt, tracks)
    old_to_new = {old: new for new, old in enumerate(learned.chain.order + learned.chain.unconnected)}
    labels = np.array([old_to_new.get(int(b), -1) if b >= 0 else -1 for b in learned.labels])
    mapping, purity = ev.body_links(labels, links, gt.link_names)
    joints = ev.compare_joints(model.doc["joints"], mapping, ev.truth_from_ground_truth(doc), learned.joint_values)
    truths = {t.name: t for t in ev.truth_from_ground_truth(doc)}
    revolute = [
        np.degrees(ev.value_error(truths[j["truth"]].values, learned.joint_values[:, i]))
        for i, j in enumerate(joints)
        if j.get("truth") and truths[j["truth"]].type == "revolute"
    ]
    result = {
        "clusters": learned.clustering.clusters,
        "bodies": len(learned.bodies),
        "purity": purity,
        "chain_links": [mapping.get(b) for b in model.doc["chain"]],
        "joints": joints,
        "revolute_value_error_deg_median": float(np.nanmedian(np.concatenate(revolute))) if revolute else None,
    }
    return result, learned, model


def section_paper(tmp: Path) -> dict[str, Any]:
    root = record(Simulation.prepare(SimConfig(trajectory="single:shoulder_lift", frames=100, seed=3)), tmp / "paper")
    tracks = track_dataset(Dataset.open(root), TrackConfig())
    rows: dict[str, Any] = {}
    for gamma in (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
        qc = learn(tracks, LearnConfig(gamma=gamma))
        rows[f"quasi_clique_gamma_{gamma}"] = {
            "clusters": qc.clustering.clusters,
            "bodies_after_merging": len(qc.bodies),
        }
    cl = learn(tracks, LearnConfig(clustering="complete"))
    rows["complete_linkage"] = {"clusters": cl.clustering.clusters, "bodies_after_merging": len(cl.bodies)}
    result, _, _ = evaluate(root, tracks, LearnConfig())
    rows["joints"] = result["joints"]
    return rows


def section_arm(tmp: Path, frames: int = 150) -> dict[str, Any]:
    root = record(Simulation.prepare(SimConfig(frames=frames, seed=1)), tmp / "arm")
    dataset = Dataset.open(root)
    tracks = track_dataset(dataset, TrackConfig())
    result, _, model = evaluate(root, tracks, LearnConfig())
    reference = {
        c.id: (dataset.rgb(c.id, 0), depth_to_mm(np.nan_to_num(dataset.depth(c.id, 0)))) for c in dataset.cameras
    }
    model = ModelStore(tmp / "model").save(replace(model, reference=reference_pngs(reference)))
    print(json.dumps(result, default=float), file=sys.stderr)
    held = record(Simulation.prepare(SimConfig(frames=60, seed=2)), tmp / "held_out")
    held_ds = Dataset.open(held)
    pts, vis = observe_dataset(model, held_ds, range(held_ds.frames))
    est = estimate_sequence(model, pts, vis).positions
    doc = json.loads((held / "ground_truth.json").read_text())
    truths = {t.name: t for t in ev.truth_from_ground_truth(doc)}
    errs = []
    for i, j in enumerate(result["joints"]):
        if j.get("truth") in truths:
            errs.append(np.degrees(ev.value_error(truths[j["truth"]].values, est[:, i])))
    e = np.concatenate(errs) if errs else np.array([np.nan])
    result["held_out_joint_error_deg_median"] = float(np.nanmedian(e))
    result["held_out_joint_error_deg_p95"] = float(np.nanpercentile(e, 95))
    result["held_out_not_estimated_share"] = float(np.isnan(e).mean())
    return result


def section_anchor(tmp: Path) -> dict[str, Any]:
    root = record(Simulation.prepare(SimConfig(frames=150, seed=1)), tmp / "anchor")
    tracks = track_dataset(Dataset.open(root), TrackConfig(backend="oracle", oracle_noise_mm=1.0))
    result, _, _ = evaluate(root, tracks, LearnConfig())
    return result


def section_prismatic(tmp: Path) -> dict[str, Any]:
    root = record(Simulation.prepare(SimConfig(mjcf=FIXTURES / "gantry.xml", frames=120, seed=1)), tmp / "gantry")
    tracks = track_dataset(Dataset.open(root), TrackConfig())
    result, _, _ = evaluate(root, tracks, LearnConfig())
    return result


def section_speed(tmp: Path) -> dict[str, Any]:
    """Learning N = 3000 tracks of T = 200 frames (bench.synthetic) three times, each in its own process that
    imports learning only (bench.scaling's), so that its peak RSS is learning's; the floor in another."""
    path = tmp / "speed.npz"
    child("make", "3000", "200", str(path))
    runs = [child("learn", str(path)) for _ in range(3)]
    floor = child("floor", str(path))["seconds"]
    learn_s = float(np.median([r["seconds"] for r in runs]))
    return {
        "tracks": 3000,
        "frames": 200,
        "learn_s_median": learn_s,
        "floor_s": floor,
        "learn_over_floor": learn_s / floor,
        "bodies": runs[0]["bodies"],
        "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
    }


SECTIONS = {
    "paper": section_paper,
    "arm": section_arm,
    "anchor": section_anchor,
    "prismatic": section_prismatic,
    "speed": section_speed,
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", choices=list(SECTIONS), default=list(SECTIONS))
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.only:
            t = time.perf_counter()
            results[name] = SECTIONS[name](Path(tmp))
            results[name]["wall_s"] = time.perf_counter() - t
    emit("structure", results)


if __name__ == "__main__":
    main()
