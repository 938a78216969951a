"""``obik servo --target NAME=VALUE,...``: the servo over the bus (``OBIK_ZENOH_*``), to a live simulator and a
gateway following it; ``obik demo servo``: the ICINCO set-up end to end (:mod:`services.control.demo`)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from services.control.servo import Record, ServoConfig, ServoError, servo
from services.errors import CliError
from shared.bus import BusSettings, open_session


def parse_target(text: str) -> dict[str, float]:
    """``NAME=VALUE,NAME=VALUE`` as a dict; raises :class:`CliError` naming the bad part."""
    out: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = part.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name or not math.isfinite(number):
            raise CliError(f"--target: expected NAME=NUMBER, got {part!r}")
        if name in out:
            raise CliError(f"--target: joint {name!r} is given twice")
        out[name] = number
    if not out:
        raise CliError("--target: name at least one joint, NAME=NUMBER")
    return out


def parse_gains(text: str) -> float | list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise CliError(f"gains must be numbers, one or one per joint (comma-separated), got {text!r}") from exc
    return values[0] if len(values) == 1 else values


def summary(record: Record) -> str:
    """The final errors (simulator's positions against the target) and the settling time, one line per joint."""
    lines = [
        f"servo {record.verdict}; settling time {'-' if record.settling_s is None else f'{record.settling_s:.1f} s'}"
    ]
    for j, name in enumerate(record.names):
        scale, unit = (np.degrees(1.0), "deg") if record.types[j] == "revolute" else (1000.0, "mm")
        err = (record.final[j] - record.target[j]) * scale
        lines.append(f"  {name:<12} target {record.target[j] * scale:9.3f} {unit}  final error {err:+.3f} {unit}")
    return "\n".join(lines)


def plot(record: Record, path: Path, title: str) -> None:
    """The joint estimates, the simulator's positions and the targets against time, one panel per joint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(record.names), 1, figsize=(8, 2.6 * len(record.names)), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        scale, unit = (np.degrees(1.0), "deg") if record.types[j] == "revolute" else (1000.0, "mm")
        ax.plot(record.t, record.estimate[:, j] * scale, label="estimate (images)")
        ax.plot(record.truth_t, record.truth[:, j] * scale, "--", label="ground truth (simulator)")
        ax.axhline(record.target[j] * scale, color="k", linewidth=0.8, label="target")
        ax.set_ylabel(f"{record.names[j]} ({unit})")
        ax.legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_servo(args: argparse.Namespace) -> int:
    """``obik servo``: exit 0 when the loop converged, 1 when it timed out or lost the estimates."""
    config = ServoConfig(
        target=parse_target(args.target),
        kp=parse_gains(args.kp),
        kd=parse_gains(args.kd),
        max_speed=args.max_speed,
        tolerance_rad=np.radians(args.tolerance_deg),
        timeout_s=args.timeout,
        stale_s=args.stale,
    )
    bus = BusSettings(connect_timeout_ms=5000)
    try:
        session = open_session(bus)
    except Exception as exc:  # zenoh raises a bare ZError when no router answers
        raise CliError(f"cannot reach the bus at {', '.join(bus.connect)}") from exc
    try:
        with session:
            record = servo(session, config)
    except (ServoError, ValueError) as exc:  # a MapError of the probe is a ValueError
        raise CliError(str(exc)) from exc
    print(summary(record))
    if args.plot is not None:
        plot(record, args.plot, f"servo to {args.target}")
        print(f"plot: {args.plot}", file=sys.stderr)
    return 0 if record.verdict == "converged" else 1
