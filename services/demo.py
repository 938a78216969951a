"""``obik demo [--mjcf FILE]``: the product end to end on the built-in scene (or a user's MJCF), over a local stack
of processes.

Start the router and the four services (the sim service on ``FILE`` through ``SIM_MJCF``); ask the simulator for
a learning run (a static segment, then the excitation trajectory) and follow it on the bus as the tracker and the
structure service work; take the published model; stop the stack; record a held-out sequence with another seed,
seen by the model's own cameras (written as ``rig.yaml`` beside it) in the scene as the learning run rendered it,
estimate its joint values with the model and print the learned structure and the joint errors against the
simulator's ground truth.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import uuid
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from services import stack
from services.errors import CliError
from shared.bus import BusSettings, open_session
from shared.messages import LearnRequest
from shared.net import free_local_port
from shared.runs import RunFollower, request_run

if TYPE_CHECKING:
    from services.sim.simulator import Simulation

RUN_DEADLINE_S = 20 * 60
LEARN_SEED = 1
HELD_OUT_SEED = 2
HELD_OUT_FRAMES = 60
STATIC_FRAMES = 40
QUIET = ("merged",)  # diagnostics the summary leaves to model.json: clusters joined as one rigid body


def held_out_simulation(mjcf: Path | None, rig: Path, frames: int, seed: int, look_seed: int) -> Simulation:
    """The simulation of a held-out sequence for a model learned from a simulator run of seed ``look_seed``: the
    trajectory of ``seed`` over ``frames`` frames, seen by the cameras of ``rig`` (the model's), rendered in the
    scene as the learning run rendered it: the generated textures of an MJCF's untextured geoms are drawn from a run's
    seed, and a model finds its keypoints again by their look. Raises the simulator's ``ValueError``s."""
    from services.sim.simulator import SimConfig, Simulation
    from shared.rig import load_rig

    first = load_rig(rig)[0]
    config = SimConfig(mjcf=mjcf, rig=rig, frames=frames, width=first.width, height=first.height)
    motion = Simulation.prepare(replace(config, seed=seed))
    if mjcf is None:  # the built-in scene is textured in its MJCF
        return motion
    look = Simulation.prepare(replace(config, seed=look_seed, frames=1))
    return Simulation(look.scene, motion.cameras, motion.qpos, motion.config, motion.motions)


def follow_run(session, run_id: str, request: LearnRequest) -> None:
    """Start the run and print its progress until the structure service is done (or anything fails)."""
    with RunFollower(session) as follower:
        if (why := request_run(session, request)) is not None:
            raise CliError(f"the simulator refused the run: {why}")
        try:
            for ev in follower.events(run_id, RUN_DEADLINE_S):
                print(f"  [{ev.service}] {ev.state}: {ev.stage} {ev.message}".rstrip(), file=sys.stderr)
                if ev.state == "failed":
                    raise CliError(f"the learning run failed in {ev.service}: {ev.message}")
        except TimeoutError as exc:
            raise CliError(f"the learning run did not finish within {RUN_DEADLINE_S // 60} minutes") from exc


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True))  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths]), *[line(r) for r in rows]])


def _report(model_dir: Path, held_out: Path) -> str:
    from services.estimation.sequence import estimate_sequence, observe_dataset
    from services.structure import evaluate as ev
    from services.structure.store import ModelStore
    from shared.dataset import Dataset

    model = ModelStore(model_dir).load()
    dataset = Dataset.open(held_out)
    points, visible = observe_dataset(model, dataset, range(dataset.frames))
    est = estimate_sequence(model, points, visible).positions
    truths = ev.truth_from_ground_truth(json.loads((held_out / "ground_truth.json").read_text()))
    matched = ev.match_by_geometry(model.doc["joints"], truths)
    rows = []
    all_err = []
    for i, j in enumerate(model.doc["joints"]):
        t = matched.get(i)
        row = [
            j["name"],
            j["type"],
            f"{j['parent']}->{j['child']}",
            "[" + ", ".join(f"{a:+.3f}" for a in j["axis"]) + "]",
        ]
        if t is None:
            rows.append([*row, "-", "-", "-", "-"])
            continue
        err = ev.value_error(t.values, est[:, i])
        scale, unit = (np.degrees(1.0), "deg") if t.type == "revolute" else (1000.0, "mm")
        all_err.append(err * scale)
        axis_err = np.degrees(ev.angle_between(t.axis, j["axis"], undirected=True))
        rows.append(
            [
                *row,
                t.name,
                f"{axis_err:.2f}",
                f"{np.nanmedian(err) * scale:.2f} {unit}",
                f"{np.nanpercentile(err, 95) * scale:.2f} {unit}",
            ]
        )
    bodies = ", ".join(
        f"{b['id']}{' (stationary)' if b['stationary'] else ''}: {b['keypoints']} keypoints"
        for b in model.doc["bodies"]
    )
    c = model.doc["clustering"]
    out = [
        f"model {model.version}: {len(model.doc['bodies'])} bodies ({c['method']}, gamma {c['gamma']}, {c['unassigned']} tracks unassigned)",
        f"bodies: {bodies}",
        f"chain: {' -> '.join(map(str, model.doc['chain']))}",
        *(f"note: {d['message']}" for d in model.doc.get("diagnostics", []) if d["kind"] not in QUIET),
        "",
        f"joints, and their errors on {dataset.frames} held-out frames (another seed):",
        _table(
            rows, ["joint", "type", "bodies", "axis (world)", "true joint", "axis err deg", "median err", "p95 err"]
        ),
    ]
    if all_err:
        e = np.concatenate(all_err)
        out.append(
            f"\nall matched joints: median {np.nanmedian(e):.2f}, p95 {np.nanpercentile(e, 95):.2f}; not estimated {np.isnan(e).mean():.0%}"
        )
    return "\n".join(out)


def _check_mjcf(mjcf: Path | None) -> Path | None:
    """The user's MJCF as an absolute path, checked to load before any process starts (None: the built-in)."""
    from services.sim.scene import load_spec

    if mjcf is None:
        return None
    try:
        load_spec(mjcf)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    return Path(mjcf).resolve()


def run_demo(args: argparse.Namespace) -> int:
    """The demo (module docstring). ``args``: ``out`` (recreated), ``frames`` (excitation frames), ``mjcf`` (a
    user's MJCF, or None for the built-in arm); ``scenario`` "servo": :mod:`services.control.demo` instead. The
    local stack listens on a free port of 127.0.0.1."""
    if getattr(args, "scenario", None) == "servo":
        from services.control.demo import run_servo_demo

        return run_servo_demo(args)
    from services.sim.recorder import record
    from services.structure.store import ModelStore
    from shared.rig import cameras_from_dicts, save_rig

    mjcf = _check_mjcf(getattr(args, "mjcf", None))
    out = Path(args.out or ".obik/demo")
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cfg = stack.StackConfig(run_dir=out / "stack", port=free_local_port())
    env = {
        "STRUCTURE_MODEL_DIR": str((out / "model").resolve()),
        "TRACKER_WORK_DIR": str((out / "runs").resolve()),
        "API_MODEL_DIR": str((out / "api-model").resolve()),
        "API_PORT": str(free_local_port()),
    }
    if mjcf is not None:
        env["SIM_MJCF"] = str(mjcf)
    print(f"starting the local stack (logs in {cfg.run_dir}) ...", file=sys.stderr)
    try:
        stack.up(cfg, env)
    except stack.StackError as exc:
        raise CliError(str(exc)) from exc
    try:
        for name, pid, alive in stack.status(cfg):
            print(f"  {name:<10} pid {pid}  {'alive' if alive else 'absent'}", file=sys.stderr)
        run_id = uuid.uuid4().hex[:8]
        request = LearnRequest(
            run_id=run_id, trajectory="multisine", frames=args.frames, static_frames=STATIC_FRAMES, seed=LEARN_SEED
        )
        print(
            f"learning run {run_id}: {request.static_frames} static + {request.frames} multisine frames"
            + (f" of {mjcf}" if mjcf else ""),
            file=sys.stderr,
        )
        with open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=5000)) as session:
            follow_run(session, run_id, request)
    finally:
        stack.down(cfg)
    print(f"recording a held-out sequence (seed {HELD_OUT_SEED}) ...", file=sys.stderr)
    rig = out / "rig.yaml"
    try:
        save_rig(rig, cameras_from_dicts(ModelStore(out / "model").load().doc["cameras"]))
        sim = held_out_simulation(mjcf, rig, HELD_OUT_FRAMES, HELD_OUT_SEED, LEARN_SEED)
    except ValueError as exc:
        raise CliError(f"cannot record the held-out sequence: {exc}") from exc
    held_out = record(sim, out / "held_out")
    print(_report(out / "model", held_out))
    return 0
