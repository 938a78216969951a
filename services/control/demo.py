"""``obik demo servo``: the ICINCO OBIK set-up closed over the bus. The local stack learns the planar 2R arm
(``services/sim/assets/zoo/planar2r.xml``) from a simulated run as ``obik demo`` does; then it runs again with the
simulator live (``SIM_LIVE``) and the api following its frame sets with the learned model, and the servo moves
the arm, every estimate from the rendered images, from (pi/4, pi/4) to (-pi/4, -pi/4) in the learned joint
coordinates (0 at the model's reference configuration, the paper's theta-hat) with Kp = 1 and Kd = (1, 0.5).
It prints the final errors against the simulator's joint values and the settling time, and plots estimate,
ground truth and target against time (``OUT/servo.png``)."""

from __future__ import annotations

import argparse
import shutil
import sys
import uuid
from pathlib import Path

import numpy as np

from services import stack
from services.control.cli import plot
from services.control.joint_map import MapError
from services.control.servo import ServoConfig, ServoError, servo
from services.demo import STATIC_FRAMES, follow_run
from services.errors import CliError
from services.structure.model_codec import ModelError
from services.structure.store import ModelStore
from shared.bus import BusSettings, open_session
from shared.messages import LearnRequest
from shared.net import free_local_port

START = (np.pi / 4, np.pi / 4)
GOAL = (-np.pi / 4, -np.pi / 4)
KP, KD = 1.0, [1.0, 0.5]
LIVE_FPS = 10
STALE_S = 10.0  # 3 cameras at 640x480 on 2 busy cores: an anchored estimate comes seconds after its frame set


def _stack(out: Path, env: dict[str, str]) -> stack.StackConfig:
    cfg = stack.StackConfig(run_dir=out / "stack", port=free_local_port())
    try:
        stack.up(cfg, env)
    except stack.StackError as exc:
        raise CliError(str(exc)) from exc
    return cfg


def run_servo_demo(args: argparse.Namespace) -> int:
    from services.sim.scene import build_scene, zoo_mjcf

    out = Path(args.out or ".obik/demo-servo")
    if getattr(args, "model", None) is not None and Path(args.model).resolve().is_relative_to(out.resolve()):
        raise CliError(f"--model {args.model} lies in the working directory {out}, which the demo recreates")
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    mjcf = zoo_mjcf("planar2r")
    env = {
        "SIM_MJCF": str(mjcf),
        "STRUCTURE_MODEL_DIR": str((out / "model").resolve()),
        "TRACKER_WORK_DIR": str((out / "runs").resolve()),
        "API_MODEL_DIR": str((out / "api-model").resolve()),
        "API_PORT": str(free_local_port()),
    }
    if getattr(args, "model", None) is not None:  # a model learned before (by this demo) is served as it is
        try:
            ModelStore(out / "api-model").save(ModelStore(args.model).load())
        except ModelError as exc:
            raise CliError(f"--model {args.model}: {exc}") from exc
    else:
        print(f"learning the planar 2R arm over the local stack (logs in {out / 'stack'}) ...", file=sys.stderr)
        cfg = _stack(out, env)
        try:
            run_id = uuid.uuid4().hex[:8]
            request = LearnRequest(run_id=run_id, frames=args.frames, static_frames=STATIC_FRAMES, seed=1)
            with open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=5000)) as session:
                follow_run(session, run_id, request)
        finally:
            stack.down(cfg)
    print(f"the stack again, the simulator live at {LIVE_FPS} frame sets/s ...", file=sys.stderr)
    cfg = _stack(out, {**env, "SIM_LIVE": "true", "SIM_FPS": str(LIVE_FPS)})
    try:
        with open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=5000)) as session:
            names = ("joint_1", "joint_2")
            print("probing the joints, then to the start (pi/4, pi/4) ...", file=sys.stderr)
            to_start = ServoConfig(  # a placing move: the plain PD law, the start's accuracy is not measured
                dict(zip(names, START, strict=True)), kp=2.0, kd=0.0, timeout_s=60, stale_s=STALE_S, anchored=False
            )
            first = servo(session, to_start)
            if first.verdict != "converged":
                raise CliError(f"the arm did not reach the start: {first.verdict}")
            print("servo to (-pi/4, -pi/4), Kp = 1, Kd = (1, 0.5) ...", file=sys.stderr)
            config = ServoConfig(dict(zip(names, GOAL, strict=True)), kp=KP, kd=KD, timeout_s=90, stale_s=STALE_S)
            record = servo(session, config, first.joint_map)
    except (ServoError, MapError) as exc:
        raise CliError(str(exc)) from exc
    finally:
        stack.down(cfg)
    if not len(record.t):
        raise CliError(f"the servo acted on no estimate ({record.verdict})")
    home = build_scene(mjcf, None, texture=False, rng=np.random.default_rng(0)).home  # the reference configuration
    jmap = record.joint_map
    truth_target = np.array(home, float)
    truth_target[jmap.joint] += jmap.sign * np.array(GOAL)
    errors = np.degrees(record.final - truth_target)
    print(f"servo {record.verdict} after {record.t[-1]:.1f} s ({len(record.t)} estimates)")
    print(f"settling time (within 0.2 deg on the estimates, to the end): {record.settling_s} s")
    for j, name in enumerate(record.names):
        print(
            f"  {name:<10} target {np.degrees(truth_target[j]):8.3f} deg (ground truth), final {np.degrees(record.final[j]):8.3f}"
            f" deg, error {errors[j]:+.3f} deg"
        )
    plot(record, out / "servo.png", "planar 2R: (pi/4, pi/4) -> (-pi/4, -pi/4), Kp = 1, Kd = (1, 0.5)")
    np.savez(
        out / "servo.npz",
        t=record.t,
        estimate=record.estimate,
        truth=record.truth,
        truth_t=record.truth_t,
        target=record.target,
    )
    print(f"plot: {out / 'servo.png'}", file=sys.stderr)
    return 0 if record.verdict == "converged" else 1
