"""``obik sim record``: write a simulation as the dataset layout of the contracts, in three overlapped stages:
rendering in the calling thread (its GL context is the thread's), the sensor noise of each frame in one worker
thread (in frame order, from the run's one generator, so the noise is what :meth:`Simulation.frames` gives),
and PNG encoding and writing in a pool of two threads (OpenCV releases the GIL). A bounded number of frames is in
flight between the stages."""

from __future__ import annotations

import json
import shutil
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from services.sim.ground_truth import ground_truth_doc
from services.sim.render import RigRenderer, Views
from services.sim.simulator import FPS, Simulation
from shared.dataset import frame_name, write_depth, write_rgb
from shared.rig import save_rig

IN_FLIGHT = 2  # frames rendered and waiting for their noise, and frames noised and waiting to be written


class RecordError(ValueError):
    """The output directory cannot be written."""


def record(sim: Simulation, out: Path, progress: Callable[[int, int], None] | None = None) -> Path:
    """Render every frame of ``sim`` into ``out`` (which must be new or empty); on failure what it wrote is removed
    (``out`` too, where it made it)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RecordError(f"output {out} exists and is not an empty directory")
    renderer = sim.renderer()  # first: where the scene cannot be rendered, nothing is written
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        _write(sim, out, renderer, progress)
    except BaseException:  # a run that failed leaves nothing in the way: what it wrote goes
        for path in [out] if created else list(out.iterdir()):
            shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        raise
    finally:
        renderer.close()
    return out


def _write(sim: Simulation, out: Path, renderer: RigRenderer, progress: Callable[[int, int], None] | None) -> None:
    (out / "scene.xml").write_text(sim.scene.to_xml())
    save_rig(out / "rig.yaml", sim.cameras)
    (out / "ground_truth.json").write_text(json.dumps(ground_truth_doc(sim.scene, sim.qpos, FPS)))
    for cam in sim.cameras:
        (out / cam.id / "rgb").mkdir(parents=True)
        (out / cam.id / "depth").mkdir(parents=True)
    total, rng = len(sim.qpos), sim.noise_rng()
    sensing: deque[Future[list[Future[None]]]] = deque()
    writing: deque[list[Future[None]]] = deque()

    def sense(k: int, views: Views) -> list[Future[None]]:
        frame = sim.sensed(k, views, rng)
        name = frame_name(k)
        jobs = []
        for c, cam in enumerate(sim.cameras):
            jobs.append(writer.submit(write_rgb, out / cam.id / "rgb" / name, frame.rgb[c]))
            jobs.append(writer.submit(write_depth, out / cam.id / "depth" / name, frame.depth_mm[c]))
        return jobs

    def settle(limit: int) -> None:
        """Wait until at most ``limit`` frames are in each stage (raising what a stage raised)."""
        while len(sensing) > limit or (sensing and sensing[0].done()):
            writing.append(sensing.popleft().result())
        while len(writing) > limit:
            for job in writing.popleft():
                job.result()

    with ThreadPoolExecutor(max_workers=2) as writer, ThreadPoolExecutor(max_workers=1) as sensor:
        for k, q in enumerate(sim.qpos):
            sim.scene.set_qpos(q)
            sensing.append(sensor.submit(sense, k, renderer.render()))
            settle(IN_FLIGHT)
            if progress:
                progress(k + 1, total)
        settle(0)
