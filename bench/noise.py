"""Accuracy against keypoint noise (issue 21), beside the published numbers.

The 2-DoF planar arm of the ICINCO OBIK paper (the zoo's ``planar2r``) and the UR5, each recorded once as a
learning run (``--static`` still frames, then ``--frames`` of the excitation, the default rig): oracle tracks (the
simulator's true tracks of the klt query pixels, :mod:`services.tracker.oracle`), with Gaussian noise of sigma
per axis added to every observation, still frames included (so the noise level is learned as a user's would be);
then learning with each clustering. Per mechanism, sigma and clustering: the structure exactly right or what is
wrong (:mod:`bench.zoo_verdict`), the bodies, and the joint errors over the learning frames (the learned joint
values against the simulator's, median and p95 over all joints and frames). The paper reports 0.21 deg at 1 mm
for the 2-DoF arm. JSON on stdout, a markdown table on stderr.

Run: ``python -m bench.noise [--sigmas MM ...] [--frames T] [--static S] [--width W --height H]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from bench.zoo import UR5, learning_simulation, track_links
from bench.zoo_verdict import body_links, problems, true_joints
from services.sim.recorder import record
from services.sim.scene import zoo_mjcf
from services.structure import evaluate as ev
from services.structure.learn import LearnConfig, learn
from services.structure.model import build_model
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset
from shared.tracks import Tracks3D

PAPER = {"planar2r": {"sigma_mm": 1.0, "median_deg": 0.21, "source": "ICINCO OBIK paper, 2-DoF planar arm"}}
SIGMAS = (0.0, 0.5, 1.0, 2.0, 5.0, 10.0)
CLUSTERINGS = ("quasi-clique", "complete")


def noisy(tracks: Tracks3D, sigma_mm: float, seed: int) -> Tracks3D:
    """``tracks`` with Gaussian noise of ``sigma_mm`` per axis on every observation."""
    rng = np.random.default_rng(seed)
    points = tracks.points + rng.normal(0.0, sigma_mm / 1000.0, tracks.points.shape).astype(np.float32)
    return dataclasses.replace(tracks, points=np.where(tracks.visible[..., None], points, np.nan))


def one_learn(tracks: Tracks3D, static: int, clustering: str, truth: dict[str, Any]) -> dict[str, Any]:
    ref = static - 1
    t = time.perf_counter()
    learned = learn(tracks, LearnConfig(clustering=clustering), static_frames=ref)
    model = build_model(learned, tracks.select_frames(range(ref, tracks.frames)), [])
    labels = model.kinematics.body
    found = problems(model.doc, labels, truth["links"], truth["names"], truth["joints"])
    mapping = body_links(labels, truth["links"], truth["names"])
    rows = ev.compare_joints(model.doc["joints"], mapping, truth["values"], learned.joint_values)
    revolute = [
        np.degrees(ev.value_error(truth["by_name"][r["truth"]].values, learned.joint_values[:, r["joint"]]))
        for r in rows
        if r.get("truth") and r["type_ok"] and truth["by_name"][r["truth"]].type == "revolute"
    ]
    flat = np.concatenate(revolute) if revolute else np.array([np.nan])
    return {
        "exactly_right": not found,
        "problems": found,
        "clusters": learned.clustering.clusters,
        "bodies": len(model.doc["bodies"]),
        "noise_mm": model.doc["noise"]["median_sigma_mm"],
        "joint_error_deg_median": float(np.nanmedian(flat)) if np.isfinite(flat).any() else None,
        "joint_error_deg_p95": float(np.nanpercentile(flat, 95)) if np.isfinite(flat).any() else None,
        "axis_error_deg_max": max((r["axis_error_deg"] for r in rows if r.get("truth")), default=None),
        "wall_s": time.perf_counter() - t,
    }


def mechanism(name: str, args: argparse.Namespace, work: Path) -> dict[str, Any]:
    mjcf = None if name == UR5 else zoo_mjcf(name)
    root = record(learning_simulation(mjcf, args.seed, args.frames, args.static, args.width, args.height), work)
    ref = args.static - 1
    tracks = track_dataset(Dataset.open(root), TrackConfig(backend="oracle", ref_frame=ref))
    doc = json.loads((root / "ground_truth.json").read_text())
    links, names = track_links(root, tracks, ref)
    values = ev.truth_from_ground_truth(doc, frames=range(ref, len(doc["qpos"])))
    truth = {
        "links": links,
        "names": names,
        "joints": true_joints(doc),
        "values": values,
        "by_name": {t.name: t for t in values},
    }
    runs = {}
    for sigma in args.sigmas:
        with_noise = noisy(tracks, sigma, args.seed)
        for clustering in CLUSTERINGS:
            run = one_learn(with_noise, args.static, clustering, truth)
            runs[f"{sigma:g}mm/{clustering}"] = {"sigma_mm": sigma, "clustering": clustering, **run}
            why = "; ".join(run["problems"]) or "exactly right"
            sys.stderr.write(f"  {name} sigma {sigma:g} mm {clustering}: {why}\n")
    return {"tracks": tracks.count, "paper": PAPER.get(name), "runs": runs}


def table(results: dict[str, Any]) -> str:
    head = "| mechanism | sigma mm | clustering | right | clusters / bodies | joint err deg median / p95 | paper |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        paper = r["paper"]
        for run in r["runs"].values():
            med, p95 = run["joint_error_deg_median"], run["joint_error_deg_p95"]
            shown = "-" if med is None else f"{med:.3f} / {p95:.3f}"
            cite = f"{paper['median_deg']} deg" if paper and run["sigma_mm"] == paper["sigma_mm"] else ""
            right = "yes" if run["exactly_right"] else "no: " + "; ".join(run["problems"])[:80]
            lines.append(
                f"| {name} | {run['sigma_mm']:g} | {run['clustering']} | {right} | {run['clusters']} / "
                f"{run['bodies']} | {shown} | {cite} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=("planar2r", UR5), default=["planar2r", UR5], metavar="NAME")
    ap.add_argument("--sigmas", nargs="*", type=float, default=list(SIGMAS))
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--static", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        results = {name: mechanism(name, args, Path(tmp) / name) for name in args.only}
    config = {k: getattr(args, k) for k in ("sigmas", "frames", "static", "seed", "width", "height")}
    print(json.dumps({"benchmark": "noise", "config": config, "mechanisms": results}, indent=2, default=float))
    sys.stderr.write("\nnoise\n" + table(results) + "\n")


if __name__ == "__main__":
    main()
