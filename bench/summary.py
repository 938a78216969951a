"""``make bench``: every benchmark in one run, one results file and one summary table.

Runs each benchmark module in its own process (as a user would, one after another on the same machine), keeps
its JSON, and writes ``bench/results/<date>-<machine>.json`` (all of it, with the machine and the seconds each
took) and ``bench/results/<date>-<machine>.md`` (the summary table, printed too): speed as ratios to the floors
measured in the same run, accuracy beside its target or the published figure, the gateway's latency. The zoo
(``bench.zoo``, hours here) is run on its own. Run: ``python -m bench.summary [--only NAMES]``.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

BENCHMARKS = ("sim_speed", "tracker", "structure", "api", "jumps", "noise")
# bench.structure's anchor section (oracle tracks with 1 mm noise) is left to bench.noise, which sweeps the noise:
# it keeps make bench under 15 minutes here
ARGS = {"structure": ["--only", "paper", "arm", "prismatic", "speed"]}
RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    """What the numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError, StopIteration):
        cpu = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "system": platform.platform()}


def machine_slug(info: dict[str, Any]) -> str:
    cpu = re.sub(r"\((r|tm)\)|cpu|@.*|processor", "", str(info["cpu"]).lower())
    return f"{info['cores']}cpu-" + "-".join(re.findall(r"[a-z0-9]+", cpu))[:40]


def run(name: str) -> tuple[dict[str, Any], float]:
    """Benchmark ``name``'s JSON (or its failure) and its wall seconds."""
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", f"bench.{name}", *ARGS.get(name, [])], capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if done.returncode != 0:
        return {"failed": done.returncode, "stderr_tail": done.stderr[-2000:]}, seconds
    return json.loads(done.stdout), seconds


def _get(doc: dict[str, Any], *path: str) -> Any:
    for key in path:
        if not isinstance(doc, dict) or key not in doc:
            return None
        doc = doc[key]
    return doc


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        value = f"{value:.3g}"
    return f"{value} {unit}".strip()


Row = tuple[str, Callable[[dict[str, Any]], Any], Callable[[dict[str, Any]], Any], str]
# (what, its value, its floor or target, unit): from the benchmarks' JSON by name
ROWS: tuple[Row, ...] = (
    (
        "recording, frame sets/s (3 RGB-D cameras 640x480)",
        lambda r: _get(r, "sim_speed", "record_frames_per_s"),
        lambda r: _get(r, "sim_speed", "render_timesteps_per_s_median"),
        "/s",
    ),
    (
        "klt tracking, frames/s per camera (with completion)",
        lambda r: _get(r, "tracker", "fps_per_camera_with_completion_median"),
        lambda r: _get(r, "tracker", "fps_per_camera_median"),
        "/s",
    ),
    (
        "learning, N=3000 T=200 (floor: NaN-aware median/MAD)",
        lambda r: _get(r, "structure", "speed", "learn_s_median"),
        lambda r: _get(r, "structure", "speed", "floor_s"),
        "s",
    ),
    ("learning peak RSS", lambda r: _get(r, "structure", "speed", "peak_rss_mb"), lambda r: None, "MB"),
    (
        "gateway latency p50 (floor: decoding the PNGs)",
        lambda r: _get(r, "api", "latency_ms_p50"),
        lambda r: _get(r, "api", "decode_ms_median"),
        "ms",
    ),
    ("gateway latency p95", lambda r: _get(r, "api", "latency_ms_p95"), lambda r: None, "ms"),
    ("gateway estimates/s, 4 clients", lambda r: _get(r, "api", "estimates_per_s_4_clients"), lambda r: None, "/s"),
    (
        "UR5 cold starts: every body found",
        lambda r: _get(r, "api", "cold_start_all_bodies_found_share"),
        lambda r: None,
        "",
    ),
    (
        "UR5 cold starts: joint error median",
        lambda r: _get(r, "api", "cold_start_joint_error_deg_median"),
        lambda r: None,
        "deg",
    ),
    (
        "UR5 cold starts: joint error p95",
        lambda r: _get(r, "api", "cold_start_joint_error_deg_p95"),
        lambda r: None,
        "deg",
    ),
    ("UR5 cold starts: latency p50", lambda r: _get(r, "api", "cold_start_latency_ms_p50"), lambda r: None, "ms"),
    ("tracker TAP-Vid AJ (UR5)", lambda r: _get(r, "tracker", "AJ"), lambda r: None, ""),
    ("tracker 3D error median (UR5)", lambda r: _get(r, "tracker", "median_mm"), lambda r: None, "mm"),
    (
        "UR5 held-out joint error median (gateway)",
        lambda r: _get(r, "api", "held_out_joint_error_deg_median"),
        lambda r: None,
        "deg",
    ),
    (
        "UR5 held-out joint error p95 (gateway)",
        lambda r: _get(r, "api", "held_out_joint_error_deg_p95"),
        lambda r: None,
        "deg",
    ),
    (
        "2-DoF arm, 1 mm noise, joint error median (paper: 0.21 deg)",
        lambda r: _get(r, "noise", "mechanisms", "planar2r", "runs", "1mm/quasi-clique", "joint_error_deg_median"),
        lambda r: _get(r, "noise", "mechanisms", "planar2r", "paper", "median_deg"),
        "deg",
    ),
    (
        "image sets 26 deg apart, followed, error median",
        lambda r: _get(r, "jumps", "followed_error_deg_median"),
        lambda r: None,
        "deg",
    ),
)


def table(results: dict[str, Any]) -> str:
    """The summary as markdown: one row per figure, its floor (or the published figure) and the ratio."""
    lines = ["| measure | value | floor (same run) or paper | value / floor |", "|---|---|---|---|"]
    for what, value_of, floor_of, unit in ROWS:
        value, floor = value_of(results), floor_of(results)
        ratio = f"{value / floor:.2f}x" if isinstance(value, float) and isinstance(floor, float) and floor else "-"
        lines.append(f"| {what} | {_fmt(value, unit)} | {_fmt(floor, unit)} | {ratio} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="*", choices=BENCHMARKS, default=list(BENCHMARKS))
    args = ap.parse_args()
    info = machine()
    results: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    for name in args.only:
        results[name], seconds[name] = run(name)
        state = "failed" if "failed" in results[name] else "done"
        sys.stderr.write(f"bench.{name}: {state} in {seconds[name]:.0f} s\n")
    stem = f"{datetime.date.today().isoformat()}-{machine_slug(info)}"
    RESULTS.mkdir(exist_ok=True)
    doc = {"date": datetime.date.today().isoformat(), "machine": info, "seconds": seconds, "results": results}
    (RESULTS / f"{stem}.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    header = f"`make bench` on {info['cpu']} ({info['cores']} cores), {doc['date']}, {sum(seconds.values()):.0f} s\n\n"
    (RESULTS / f"{stem}.md").write_text(header + table(results))
    print(header + table(results), end="")
    sys.stderr.write(f"results: {RESULTS / stem}.json and .md\n")


if __name__ == "__main__":
    main()
