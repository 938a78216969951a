"""Track quality per link on the mechanism zoo (issue 19): what reaches the learner from the images, link by link.

For each mechanism and seed: the learning run ``bench.zoo`` records (``--static`` still frames, then ``--frames``
of the excitation, the default rig), tracked as the tracker service tracks it (klt, the depth-aided completion,
lifting and fusion; the last still frame the reference), and the simulator's true tracks of the same queries
(:meth:`services.sim.ground_truth.GroundTruth.point_tracks`). Over the excitation frames, per true link (the link
a track's query pixel lies on): the tracks it got, those seen in at least 80% of the frames, the share of the
frames the link's points are in view that its tracks are seen in, and their errors against the truth: 2D (px, in
the track's own camera) median and share over 4 px, 3D (mm) median and 90th percentile, and the depth error along
the camera's axis (median of each track's median, signed: positive is too deep). A link the learner misses shows
here as few tracks, a low seen share or errors beyond its motion against its neighbours.

Run: ``python -m bench.zoo_tracking [--only NAMES] [--seeds N] [--first-seed S] [--keep DIR] [--learn]``;
``--keep`` keeps each recording and its tracks (``DIR/NAME-SEED/learn``, ``DIR/NAME-SEED/tracks.npz``) and reuses
those found there; ``--learn`` learns each run as the structure service does (the depth check included) and adds
its structure verdict (:func:`bench.zoo.structure_verdict`: exactly right or what is wrong, what it says), a quick
sweep of many seeds without ``bench.zoo``'s held-out recordings. JSON on stdout, a markdown table on stderr.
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

from bench.zoo import add_run_arguments, learned_model, record_learning_run, structure_verdict
from services.sim.ground_truth import GroundTruth
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset
from shared.rig import Camera
from shared.tracks import Tracks3D, load_tracks, save_tracks

KEPT_SHARE = 0.8  # a track seen in this share of the excitation frames is kept through it
OFF_PX = 4.0


def true_tracks(gt: GroundTruth, tracks: Tracks3D, ref: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The simulator's tracks of ``tracks``' queries (their positions in frame ``ref``): points (T, N, 3), pixels
    (T, N, 2) in each track's camera, visible (T, N) and the true link (N,) (-1: the query saw nothing)."""
    T, N = tracks.visible.shape
    points, uv = np.full((T, N, 3), np.nan), np.full((T, N, 2), np.nan)
    visible, link = np.zeros((T, N), bool), np.full(N, -1)
    queries = {cid: tracks.uv[ref, tracks.camera == ci] for ci, cid in enumerate(tracks.camera_ids)}
    for ci, found in enumerate(gt.point_tracks(queries, ref_frame=ref).values()):
        mine = tracks.camera == ci
        points[:, mine], uv[:, mine], visible[:, mine], link[mine] = found.points, found.uv, found.visible, found.link
    return points, uv, visible, link


def link_quality(
    tracks: Tracks3D,
    cameras: list[Camera],
    truth: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    names: list[str],
    frames: range,
) -> dict[str, dict[str, float]]:
    """Per link of ``names``, the figures of the module docstring over ``frames``, from ``tracks`` (their
    cameras ``cameras``, in the order of ``tracks.camera_ids``) and their ``truth`` (:func:`true_tracks`)."""
    points, uv, visible, link = truth
    f = np.asarray(frames)
    out: dict[str, dict[str, float]] = {}
    for li, name in enumerate(names):
        mine = np.flatnonzero(link == li)
        seen = tracks.visible[f][:, mine]
        truly = visible[f][:, mine]
        both = seen & truly
        row: dict[str, float] = {
            "tracks": float(len(mine)),
            "kept": float((seen.mean(0) >= KEPT_SHARE).sum()) if len(mine) else 0.0,
            "seen_share": float(both.sum() / truly.sum()) if truly.sum() else float("nan"),
        }
        e2 = np.linalg.norm(tracks.uv[f][:, mine] - uv[f][:, mine], axis=-1)[both]
        e3 = 1000 * np.linalg.norm(tracks.points[f][:, mine] - points[f][:, mine], axis=-1)[both]
        row["px_median"] = float(np.median(e2)) if len(e2) else float("nan")
        row["px_off_share"] = float((e2 > OFF_PX).mean()) if len(e2) else float("nan")
        row["mm_median"] = float(np.median(e3)) if len(e3) else float("nan")
        row["mm_p90"] = float(np.percentile(e3, 90)) if len(e3) else float("nan")
        row["depth_mm_median"] = _depth_error(tracks, cameras, points, both, mine, f)
        out[name] = row
    return out


def _depth_error(
    tracks: Tracks3D, cameras: list[Camera], points: np.ndarray, both: np.ndarray, mine: np.ndarray, f: np.ndarray
) -> float:
    """The median over tracks ``mine`` of each one's median signed depth error (mm) along its camera's axis."""
    per_track = []
    for j, n in enumerate(mine):
        k = f[both[:, j]]
        if len(k) == 0:
            continue
        T = cameras[tracks.camera[n]].T_world_cam
        axis, centre = T[:3, 2], T[:3, 3]
        per_track.append(np.median((tracks.points[k, n] - centre) @ axis - (points[k, n] - centre) @ axis))
    return 1000 * float(np.median(per_track)) if per_track else float("nan")


def one_run(name: str, seed: int, args: argparse.Namespace, work: Path) -> dict[str, Any]:
    """One run's figures per link, with the seconds it took."""
    t = time.perf_counter()
    root, saved = work / "learn", work / "tracks.npz"
    if not (root / "ground_truth.json").exists():
        record_learning_run(name, seed, args, root)
    dataset, ref = Dataset.open(root), args.static - 1
    if saved.exists():
        tracks = load_tracks(saved)
    else:
        tracks = track_dataset(dataset, TrackConfig(ref_frame=ref))
        save_tracks(saved, tracks)
    gt = GroundTruth.load(root)
    cameras = [dataset.camera(c) for c in tracks.camera_ids]
    truth = true_tracks(gt, tracks, ref)
    links = link_quality(tracks, cameras, truth, gt.link_names, range(ref, tracks.frames))
    out: dict[str, Any] = {"seed": seed, "links": links}
    if args.learn:
        doc = json.loads((root / "ground_truth.json").read_text())
        out["verdict"] = structure_verdict(learned_model(dataset, tracks, ref), doc, truth[3], gt.link_names)
    return out | {"wall_s": time.perf_counter() - t}


def _said(run: dict[str, Any]) -> str:
    """A run's structure verdict in a few words (empty where it was not learned)."""
    if "verdict" not in run:
        return ""
    v = run["verdict"]
    said = f", {v['unseen_surfaces']} unseen surfaces said" if v["unseen_surfaces"] else ""
    return ": exactly right" + said if v["exactly_right"] else f": wrong ({'; '.join(v['problems'])}){said}"


def summary(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per link: the median over the runs of each figure (tracks and kept: the mean)."""
    out: dict[str, dict[str, float]] = {}
    for link in runs[0]["links"]:
        rows = [r["links"][link] for r in runs]
        out[link] = {
            k: float(np.mean([r[k] for r in rows]) if k in ("tracks", "kept") else np.nanmedian([r[k] for r in rows]))
            for k in rows[0]
        }
    return out


def markdown_table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = [
        "| mechanism | link | tracks | kept >= 80% | seen share | 2D px median | > 4 px | 3D mm median / p90 | depth mm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for mech, links in results.items():
        for link, r in links.items():
            lines.append(
                f"| {mech} | {link} | {r['tracks']:.0f} | {r['kept']:.0f} | {r['seen_share']:.2f} | "
                f"{r['px_median']:.2f} | {r['px_off_share']:.3f} | {r['mm_median']:.2f} / {r['mm_p90']:.1f} | "
                f"{r['depth_mm_median']:+.2f} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap, seeds=3)
    ap.add_argument("--keep", type=Path, help="keep (and reuse) the recordings and tracks under this folder")
    ap.add_argument("--learn", action="store_true", help="learn each run too and say whether it is exactly right")
    args = ap.parse_args(argv)
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        for name in args.only:
            runs = []
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                runs.append(one_run(name, seed, args, base / f"{name}-{seed}"))
                sys.stderr.write(f"  {name} seed {seed}: {runs[-1]['wall_s']:.0f} s{_said(runs[-1])}\n")
            results[name] = {"links": summary(runs), "runs": runs}
    config = {k: getattr(args, k) for k in ("seeds", "first_seed", "frames", "static", "width", "height")}
    print(json.dumps({"benchmark": "zoo_tracking", "config": config, "mechanisms": results}, indent=2))
    sys.stderr.write("\nzoo_tracking\n" + markdown_table({n: r["links"] for n, r in results.items()}) + "\n")


if __name__ == "__main__":
    main()
