"""Simulator speed: timesteps per second for 3 cameras at 640x480 (RGB + depth, shadows off), and the wall
time of recording 120 frames. Run: ``python -m bench.sim_speed``."""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.report import emit
from services.sim.recorder import record
from services.sim.render import RigRenderer
from services.sim.simulator import SimConfig, Simulation


def main() -> None:
    sim = Simulation.prepare(SimConfig(frames=120))
    renderer = RigRenderer(sim.scene, sim.cameras)
    times = []
    for q in sim.qpos[:40]:
        t = time.perf_counter()
        sim.scene.set_qpos(q)
        renderer.render()
        times.append(time.perf_counter() - t)
    renderer.close()
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        record(sim, Path(tmp) / "ds")
        record_s = time.perf_counter() - t
    emit(
        "sim_speed",
        {
            "cameras": len(sim.cameras),
            "image": "640x480",
            "render_timesteps_per_s_median": 1.0 / statistics.median(times[5:]),
            "record_120_frames_s": record_s,
            "record_frames_per_s": 120 / record_s,
        },
    )


if __name__ == "__main__":
    main()
