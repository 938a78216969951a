"""``obik sim record``: write a simulation as the dataset layout of the contracts, PNG encoding overlapped with
rendering in a small thread pool (OpenCV releases the GIL)."""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

from services.sim.ground_truth import ground_truth_doc
from services.sim.simulator import FPS, Simulation
from shared.dataset import frame_name, write_depth, write_rgb
from shared.rig import save_rig


class RecordError(ValueError):
    """The output directory cannot be written."""


def record(sim: Simulation, out: Path, progress: Callable[[int, int], None] | None = None) -> Path:
    """Render every frame of ``sim`` into ``out`` (which must be new or empty)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RecordError(f"output {out} exists and is not an empty directory")
    out.mkdir(parents=True, exist_ok=True)
    (out / "scene.xml").write_text(sim.scene.to_xml())
    save_rig(out / "rig.yaml", sim.cameras)
    (out / "ground_truth.json").write_text(json.dumps(ground_truth_doc(sim.scene, sim.qpos, FPS)))
    for cam in sim.cameras:
        (out / cam.id / "rgb").mkdir(parents=True)
        (out / cam.id / "depth").mkdir(parents=True)
    total = len(sim.qpos)
    pending: list[Future[None]] = []
    with ThreadPoolExecutor(max_workers=2) as pool:
        for frame in sim.frames():
            name = frame_name(frame.index)
            for c, cam in enumerate(sim.cameras):
                pending.append(pool.submit(write_rgb, out / cam.id / "rgb" / name, frame.rgb[c]))
                pending.append(pool.submit(write_depth, out / cam.id / "depth" / name, frame.depth_mm[c]))
            if progress:
                progress(frame.index + 1, total)
            while len(pending) > 8 * len(sim.cameras):
                pending.pop(0).result()
        for f in pending:
            f.result()
    return out
