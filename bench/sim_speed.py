"""Simulator speed: timesteps per second for 3 cameras at 640x480 (RGB + depth, shadows off), and the wall
time of recording 120 frames (rendering, noise, PNG encoding and writing), with the CPU seconds (all threads)
each takes per frame set: on a loaded machine the wall rate says how much of the cores it got, the CPU time what
it costs. Run: ``python -m bench.sim_speed``."""

from __future__ import annotations

import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.report import emit
from services.sim.recorder import record
from services.sim.render import RigRenderer
from services.sim.simulator import SimConfig, Simulation


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    sim = Simulation.prepare(SimConfig(frames=120))
    renderer = RigRenderer(sim.scene, sim.cameras)
    times = []
    cpu = _cpu_s()
    for q in sim.qpos[:40]:
        t = time.perf_counter()
        sim.scene.set_qpos(q)
        renderer.render()
        times.append(time.perf_counter() - t)
    render_cpu_ms = 1000 * (_cpu_s() - cpu) / 40
    renderer.close()
    with tempfile.TemporaryDirectory() as tmp:
        cpu = _cpu_s()
        t = time.perf_counter()
        record(sim, Path(tmp) / "ds")
        record_s = time.perf_counter() - t
        record_cpu_ms = 1000 * (_cpu_s() - cpu) / 120
    emit(
        "sim_speed",
        {
            "cameras": len(sim.cameras),
            "image": "640x480",
            "render_timesteps_per_s_median": 1.0 / statistics.median(times[5:]),
            "record_120_frames_s": record_s,
            "record_frames_per_s": 120 / record_s,
            "render_cpu_ms_per_set": render_cpu_ms,
            "record_cpu_ms_per_set": record_cpu_ms,
        },
    )


if __name__ == "__main__":
    main()
