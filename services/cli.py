"""The ``obik`` command line (tree in the contracts). Each command parses its arguments, calls a service core
and prints the result on stdout; progress goes to stderr. Bad input ends in one line naming the problem and
exit code 2."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from services.errors import CliError

EXIT_USAGE = 2


def _frames_range(text: str) -> tuple[int, int | None]:
    """``A:B`` (either side may be empty) as a half-open frame range."""
    try:
        a, _, b = text.partition(":")
        start = int(a) if a else 0
        stop = int(b) if b else None
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected A:B frame range, got {text!r}") from exc
    if start < 0 or (stop is not None and stop <= start):
        raise argparse.ArgumentTypeError(f"empty or negative frame range {text!r}")
    return start, stop


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from exc
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def _later(module: str, name: str) -> Callable[[argparse.Namespace], int]:
    """The command ``module.name``, imported when it runs: ``obik --help`` and the light commands start without
    MuJoCo, OpenCV or FastAPI."""

    def run(args: argparse.Namespace) -> int:
        command: Callable[[argparse.Namespace], int] = getattr(importlib.import_module(module), name)
        return command(args)

    return run


def _cmd_ping(args: argparse.Namespace) -> int:
    from shared import topics
    from shared.bus import BusSettings, alive_services, open_session
    from shared.messages import InvalidName

    try:
        keys = topics.mechanism_keys(args.mechanism)
    except InvalidName as exc:
        raise CliError(str(exc)) from exc
    try:
        # a client that listens nowhere, also inside the router's container, where OBIK_ZENOH_LISTEN is the router's
        # and without the router's configuration file, which is not a client's
        settings = BusSettings(listen=[], config=None, connect_timeout_ms=int(args.timeout * 1000))
        with open_session(settings) as session:
            alive = set(alive_services(session, timeout_s=args.timeout, keys=keys))
    except Exception as exc:  # zenoh raises a bare ZError when no router answers
        raise CliError(f"cannot reach the bus at {', '.join(BusSettings().connect)}") from exc
    missing = [name for name in args.services if name not in alive]
    print("absent: " + ", ".join(missing) if missing else "present: " + ", ".join(args.services))
    return 1 if missing else 0


def _cmd_bus(args: argparse.Namespace) -> int:
    from shared.access import setup

    try:
        config = setup(args.dir)
    except OSError as exc:
        raise CliError(f"cannot write the bus credentials under {args.dir}: {exc.strerror}") from exc
    print(config)
    return 0


def _stack_config(args: argparse.Namespace):
    from services.stack import StackConfig

    return StackConfig(
        run_dir=Path(args.run_dir), host=args.host, port=args.port, timeout_s=args.timeout, secure=args.secure
    )


def _cmd_stack(args: argparse.Namespace) -> int:
    from services import stack

    cfg = _stack_config(args)
    try:
        if args.action == "up":
            pids = stack.up(cfg)
            print(f"stack up on {cfg.endpoint}, run directory {cfg.run_dir}")
            for name, pid in pids.items():
                print(f"  {name:<10} pid {pid}")
        elif args.action == "down":
            stopped = stack.down(cfg)
            print("stopped: " + (", ".join(stopped) if stopped else "nothing was running"))
        else:
            rows = stack.status(cfg)
            print(f"{'process':<10} {'pid':>8}  bus")
            for proc, maybe_pid, alive in rows:
                print(f"{proc:<10} {maybe_pid or '-':>8}  {'alive' if alive else 'absent'}")
            return 0 if all(alive for _, _, alive in rows) else 1
    except stack.StackError as exc:
        raise CliError(str(exc)) from exc
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="obik", description="Learn the kinematic structure of a mechanism from RGB-D cameras."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("sim", help="the simulator").add_subparsers(dest="sim_command", required=True)
    rec = sim.add_parser("record", help="render a dataset with ground truth")
    rec.add_argument("--out", required=True, type=Path, help="dataset directory to write")
    rec.add_argument("--mjcf", type=Path, help="a user MJCF (default: the built-in UR5-class arm)")
    rec.add_argument("--rig", type=Path, help="camera rig YAML (default: 3 cameras fitted to the mechanism)")
    rec.add_argument(
        "--mjcf-cameras", action="store_true", help="the MJCF's own fixed world cameras instead of a fitted rig"
    )
    rec.add_argument("--trajectory", default="multisine", help="static | single:<joint> | sequential | multisine")
    rec.add_argument("--frames", type=_positive_int, default=120)
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--width", type=_positive_int, default=640)
    rec.add_argument("--height", type=_positive_int, default=480)
    rec.add_argument("--depth-noise", choices=("none", "default"), default="default")
    rec.add_argument("--rgb-noise", type=float, default=0.0, help="std of Gaussian RGB noise, 8-bit levels")
    rec.add_argument("--shadows", action="store_true")
    rec.add_argument(
        "--reflections", action="store_true", help="render reflective materials as mirrors (phantom moving keypoints)"
    )
    rec.add_argument("--no-texture", action="store_true", help="do not texture untextured geoms of a user MJCF")
    rec.set_defaults(func=_later("services.sim.cli", "record"))

    trk = sub.add_parser("track", help="track keypoints of a dataset into a tracks file")
    trk.add_argument("dataset", type=Path)
    trk.add_argument("--out", required=True, type=Path)
    trk.add_argument("--tracker", choices=("klt", "oracle", "cotracker3"), default="klt")
    trk.add_argument("--frames", type=_frames_range)
    trk.add_argument("--points", type=_positive_int, default=600, help="query points per camera")
    trk.add_argument("--checkpoint", type=Path, help="the cotracker3 tracker's weights (a CoTracker3 .pth file)")
    trk.set_defaults(func=_later("services.tracker.cli", "track"))

    lrn = sub.add_parser("learn", help="learn a kinematic model")
    lrn.add_argument("dataset", type=Path, nargs="?")
    lrn.add_argument("--tracks", type=Path)
    lrn.add_argument("--out", required=True, type=Path)
    lrn.add_argument("--static", type=Path, help="a static dataset (or tracks file) for the noise level")
    lrn.add_argument("--tracker", choices=("klt", "oracle", "cotracker3"), default="klt")
    lrn.add_argument("--checkpoint", type=Path, help="the cotracker3 tracker's weights (a CoTracker3 .pth file)")
    lrn.add_argument("--clustering", choices=("quasi-clique", "complete"), default="quasi-clique")
    lrn.add_argument("--gamma", type=float, default=0.7)
    lrn.add_argument("--frames", type=_frames_range)
    lrn.set_defaults(func=_later("services.structure.cli", "learn"))

    est = sub.add_parser("estimate", help="joint values of a dataset or tracks file with a learned model")
    est.add_argument("dataset", type=Path, nargs="?")
    est.add_argument("--model", required=True, type=Path)
    est.add_argument("--tracks", type=Path)
    est.add_argument("--frames", type=_frames_range)
    est.set_defaults(func=_later("services.structure.cli", "estimate"))

    rep = sub.add_parser("report", help="rebuild a model's report (MODEL_DIR/report/index.html)")
    rep.add_argument("--model", required=True, type=Path)
    rep.set_defaults(func=_later("services.structure.cli", "report"))

    exp = sub.add_parser("export", help="a learned model as URDF (meshes beside it) or MJCF")
    exp.add_argument("--model", required=True, type=Path)
    exp.add_argument("--format", required=True, choices=("urdf", "mjcf"))
    exp.add_argument("--out", required=True, type=Path)
    exp.set_defaults(func=_later("services.structure.cli", "export"))

    srv = sub.add_parser("serve", help="the HTTP gateway alone, model from disk")
    srv.add_argument("--model", required=True, type=Path)
    srv.add_argument("--host", default="127.0.0.1")
    srv.add_argument("--port", type=int, default=8000)
    srv.set_defaults(func=_later("services.api.serve", "serve"))

    stk = sub.add_parser("stack", help="the services as local processes on a local router")
    stk.add_argument("action", choices=("up", "down", "status"))
    stk.add_argument("--run-dir", default=os.environ.get("OBIK_RUN_DIR", ".obik/run"))
    stk.add_argument("--host", default="127.0.0.1")
    stk.add_argument("--port", type=int, default=7447)
    stk.add_argument("--timeout", type=float, default=60.0, help="at most this many seconds to wait for the services")
    stk.add_argument(
        "--secure", action="store_true", help="authenticated bus with access control (credentials in RUN_DIR/bus)"
    )
    stk.set_defaults(func=_cmd_stack)

    bus = sub.add_parser("bus", help="bus security: 'setup DIR' writes credentials and the router's access control")
    bus.add_argument("action", choices=("setup",))
    bus.add_argument("dir", type=Path, metavar="DIR")
    bus.set_defaults(func=_cmd_bus)

    png = sub.add_parser("ping", help="exit 0 when the named services are present on the bus (OBIK_ZENOH_*)")
    png.add_argument("services", nargs="+", metavar="SERVICE", help="router, sim, tracker, structure or api")
    png.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the bus")
    png.add_argument(
        "--mechanism",
        default="",
        help="the services of this mechanism (its keys obik/<mechanism>/...; default: the default one's)",
    )
    png.set_defaults(func=_cmd_ping)

    srv = sub.add_parser("servo", help="close a PD loop on live joint estimates (a live simulator on the bus)")
    srv.add_argument(
        "--target",
        required=True,
        help="NAME=VALUE,...: the mechanism's joints (rad, m), or learned joints (joint_1, ...: 0 at the reference)",
    )
    srv.add_argument("--kp", default="1", help="proportional gain 1/s, one or one per joint (comma-separated)")
    srv.add_argument("--kd", default="0.5", help="derivative gain, one or one per joint")
    srv.add_argument("--max-speed", type=float, default=0.4, help="rad/s (or m/s)")
    srv.add_argument("--tolerance-deg", type=float, default=0.2, help="converged within this, 3 estimates in a row")
    srv.add_argument("--timeout", type=float, default=60.0, help="seconds")
    srv.add_argument(
        "--stale",
        type=float,
        default=10.0,
        help="seconds: an older estimate is never acted on, none for this long: lost",
    )
    srv.add_argument("--plot", type=Path, help="write a plot of estimate, truth and target against time")
    srv.set_defaults(func=_later("services.control.cli", "run_servo"))

    demo = sub.add_parser("demo", help="the end-to-end demo (what the README's first command runs)")
    demo.add_argument("scenario", nargs="?", choices=("servo",), help="servo: the ICINCO visual servoing demo")
    demo.add_argument("--out", type=Path, help="working directory (recreated; default .obik/demo or .obik/demo-servo)")
    demo.add_argument("--frames", type=_positive_int, default=150)
    demo.add_argument("--mjcf", type=Path, help="a user MJCF to run the demo on (default: the built-in UR5-class arm)")
    demo.add_argument("--model", type=Path, help="servo: a planar 2R model learned before (skips learning)")
    demo.set_defaults(func=_later("services.demo", "run_demo"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CliError as exc:
        print(f"obik {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
