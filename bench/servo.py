"""Servo benchmark: visual servoing of a learned mechanism (the UR5 of ``obik demo`` by default) to random
reachable targets, every estimate from the live simulator's rendered images through the learned model, over the bus.

The local stack runs with the simulator live (``SIM_LIVE``, the arm standing at home) and the api following its
frame sets with ``--model``; the servo (:mod:`services.control.servo`) probes which learned joint stands for
which of the simulator's joints, then ``--targets`` targets are drawn (``--seed``): uniformly within the inner
``1 - 2 MARGIN`` of each learned joint's range (learned coordinates, 0 at the model's reference configuration,
which is the simulator's home), collision-free at the target and along the straight joint-space path from the one
before (MuJoCo's contacts of the scene). The servo goes to each in turn (PD, ``--kp``, ``--kd``); per target the
final error per joint of the simulator's joint values against the target (home plus the target, signed by the
probe) and the settling time. Writes ``--plot`` (estimate, ground truth and target against time).
Run: ``python -m bench.servo --model .obik/demo/model [--mjcf FILE] [--targets 5] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from bench.live import live_stack
from bench.report import emit
from services.control.joint_map import JointMap
from services.control.servo import EstimateFeed, Record, ServoConfig, SimLink, probe, servo
from services.sim.scene import Scene, build_scene
from services.structure.store import ModelStore
from shared.bus import BusSettings, open_session
from shared.rig import cameras_from_dicts

MARGIN = 0.05  # of each learned range, left out on each side
PATH_SAMPLES = 10  # configurations checked for contacts on the way from one target to the next
DRAWS = 1000  # candidate targets drawn at most
STALE_S = 10.0  # 3 cameras at 640x480 on 2 busy cores: an anchored estimate comes 4-6 s after its frame set
WARM_UP_S = 120.0
BOUND_DEG = 1.0  # issue 20: final error under 1 deg per joint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=Path(".obik/demo/model"))
    ap.add_argument("--mjcf", type=Path)
    ap.add_argument("--targets", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--kp", type=float, default=1.0)
    ap.add_argument("--kd", type=float, default=0.5)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per target")
    ap.add_argument("--plot", type=Path, default=Path("bench/results/servo.png"))
    args = ap.parse_args()
    model = ModelStore(args.model).load()
    cameras = cameras_from_dicts(model.doc["cameras"])
    ranges = np.array([j["range"] for j in model.doc["joints"]], float)
    scene = build_scene(args.mjcf, None, texture=False, rng=np.random.default_rng(0))
    with live_stack(model, args.fps, args.mjcf) as cfg:
        with open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=5000)) as session:
            runs, targets = run(session, model.joint_names, ranges, scene, args)
    plot(runs, scene.home, model.joint_names, args.plot)
    print(f"plot: {args.plot}", file=sys.stderr)
    results = score(runs, targets, scene.home)
    emit("servo", {"cameras": len(cameras), "size": f"{cameras[0].width}x{cameras[0].height}", **results})


def run(
    session, names: list[str], ranges: np.ndarray, scene: Scene, args: argparse.Namespace
) -> tuple[list[Record], np.ndarray]:
    """Probe, draw the targets, servo to each; the records and the targets (T, I) in learned coordinates."""
    config = ServoConfig({}, kp=args.kp, kd=args.kd, timeout_s=args.timeout, stale_s=STALE_S)
    feed = EstimateFeed(session)
    try:
        if feed.after(0.0, WARM_UP_S) is None:  # the scene prepared, the model served and its first (cold) estimate
            raise SystemExit(f"no live estimate on obik/joints within {WARM_UP_S:.0f} s")
        jmap, _ = probe(SimLink(session), feed, config)
    finally:
        feed.close()
    targets = draw_targets(scene, jmap, ranges, args.targets, np.random.default_rng(args.seed))
    runs = []
    for k, target in enumerate(targets):
        print(f"target {k + 1}/{len(targets)}: {np.round(np.degrees(target), 2)} deg (learned)", file=sys.stderr)
        goal = ServoConfig(
            dict(zip(names, target, strict=True)), kp=args.kp, kd=args.kd, timeout_s=args.timeout, stale_s=STALE_S
        )
        record = servo(session, goal, jmap)
        runs.append(record)
        print(
            f"  {record.verdict}, errors {np.round(truth_errors(record, scene.home, target), 3)} deg", file=sys.stderr
        )
    return runs, targets


def to_scene(home: np.ndarray, jmap: JointMap, learned: np.ndarray) -> np.ndarray:
    """The simulator's joint values (J,) of learned values (I,): home, each mapped joint moved by its value."""
    q = np.array(home, float)
    q[jmap.joint] += jmap.sign * np.asarray(learned, float)
    return q


def draw_targets(scene: Scene, jmap: JointMap, ranges: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` targets (n, I) within the inner part of the learned ``ranges`` (I, 2), free of contacts at the target
    and on the straight path from the one before (from home for the first), within the simulator's ranges."""
    lo, hi = ranges[:, 0] + MARGIN * np.ptp(ranges, 1), ranges[:, 1] - MARGIN * np.ptp(ranges, 1)
    slo, shi = np.array([j.range for j in scene.joints]).T
    out: list[np.ndarray] = []
    previous = np.zeros(len(ranges))
    for _ in range(DRAWS):
        if len(out) == n:
            break
        candidate = rng.uniform(lo, hi)
        path = [
            to_scene(scene.home, jmap, previous + s * (candidate - previous)) for s in np.linspace(0, 1, PATH_SAMPLES)
        ]
        if all((slo <= q).all() and (q <= shi).all() and not _touching(scene, q) for q in path):
            out.append(candidate)
            previous = candidate
    if len(out) < n:
        raise SystemExit(f"only {len(out)} of {n} collision-free targets in {DRAWS} draws")
    return np.array(out)


def _touching(scene: Scene, q: np.ndarray) -> bool:
    scene.set_qpos(q)
    return bool(scene.penetrating_contacts())


def truth_errors(record: Record, home: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per learned joint (I,), deg: the simulator's final joint value minus the target's, in learned coordinates."""
    jmap = record.joint_map
    return np.degrees(jmap.sign * (record.final[jmap.joint] - to_scene(home, jmap, target)[jmap.joint]))


def score(runs: list[Record], targets: np.ndarray, home: np.ndarray) -> dict[str, object]:
    """Per target its verdict, settling time, estimates and final errors; over targets the spread of the errors."""
    errors = np.array([truth_errors(r, home, t) for r, t in zip(runs, targets, strict=True)])  # (T, I) deg
    worst = np.abs(errors).max(1)
    return {
        "targets_deg": np.round(np.degrees(targets), 2).tolist(),
        "verdicts": [r.verdict for r in runs],
        "settling_s": [r.settling_s for r in runs],
        "servo_s": [float(r.t[-1]) if len(r.t) else None for r in runs],
        "estimates": [len(r.t) for r in runs],
        "final_error_deg": np.round(errors, 3).tolist(),
        "worst_joint_error_deg_per_target": np.round(worst, 3).tolist(),
        "worst_joint_error_deg_median": float(np.median(worst)),
        "worst_joint_error_deg_max": float(worst.max()),
        "abs_error_deg_median": float(np.median(np.abs(errors))),
        f"targets_within_{BOUND_DEG:g}_deg": int((worst < BOUND_DEG).sum()),
    }


def plot(runs: list[Record], home: np.ndarray, names: list[str], path: Path) -> None:
    """Estimate, ground truth and target of every learned joint against time, the targets one after another."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(names), 1, figsize=(10, 2.2 * len(names)), sharex=True, squeeze=False)
    offset = 0.0
    for record in (r for r in runs if len(r.t)):
        jmap = record.joint_map
        for i, ax in enumerate(axes[:, 0]):
            j, s = int(jmap.joint[i]), float(jmap.sign[i])
            learned = lambda v, zero, s=s: np.degrees(s * (v - zero))  # noqa: E731
            ax.plot(offset + record.t, learned(record.estimate[:, j], jmap.offset[i]), "C0", label="estimate (images)")
            ax.plot(offset + record.truth_t, learned(record.truth[:, j], home[j]), "C1--", label="ground truth")
            ax.plot(
                offset + record.t[[0, -1]], [learned(record.target[j], jmap.offset[i])] * 2, "k", lw=0.8, label="target"
            )
        offset += (record.t[-1] if len(record.t) else 0.0) + 2.0
    for i, ax in enumerate(axes[:, 0]):
        ax.set_ylabel(f"{names[i]} (deg)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    axes[0, 0].legend(handles[:3], labels[:3], fontsize=8, loc="best")
    axes[-1, 0].set_xlabel("time (s), the targets one after another")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    main()
