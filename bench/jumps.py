"""Image sets far apart: the gateway's joint errors when a client's image sets jump, as in the compose test.

A learning run as the stack makes one (12 still frames then 60 frames of single:shoulder_lift, 640x480, klt tracks
with the last still frame as reference, learning with the still frames' noise), then held-out recordings of the
same motion with other seeds, 12 frames each: consecutive frames up to 26 deg apart. Each held-out sequence is
posted in order to one gateway (``followed``), and each frame to a new gateway (``first``: nothing to follow).
Per mode: the median and p95 of the shoulder_lift errors over all held-out frames, the share of null answers and
the median latency. Run: ``python -m bench.jumps [--seeds 7 8 9]``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from fastapi.testclient import TestClient

from bench.report import emit
from bench.zoo import learning_simulation
from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.settings import ApiSettings
from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from services.structure.learn import LearnConfig, learn
from services.structure.model import build_model
from services.structure.model_codec import Model
from services.structure.store import ModelStore
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset, depth_to_mm
from tests.conftest import image_set_files

TRAJECTORY = "single:shoulder_lift"
STATIC = 12


def learned_model(work: Path) -> Model:
    ds = Dataset.open(record(learning_simulation(None, 0, 60, STATIC, 640, 480, TRAJECTORY), work / "learn"))
    ref = STATIC - 1
    tracks = track_dataset(ds, TrackConfig(ref_frame=ref))
    learned = learn(tracks, LearnConfig(), cameras=list(ds.cameras), static_frames=ref)
    reference = {c.id: (ds.rgb(c.id, ref), depth_to_mm(ds.depth(c.id, ref))) for c in ds.cameras}
    motion = tracks.select_frames(range(ref, tracks.frames))
    return ModelStore(work / "model").save(build_model(learned, motion, list(ds.cameras), reference))


def posted(model: Model, held: Dataset, fresh: bool) -> tuple[np.ndarray, list[float]]:
    """shoulder_lift's errors (deg, NaN where null) and the latencies of the held-out frames posted in order on
    one stream, or (``fresh``) each as a cold start."""
    doc = json.loads((held.root / "ground_truth.json").read_text())
    truths = [t for t in ev.truth_from_ground_truth(doc) if t.name == "shoulder_lift"]
    ((i, truth),) = ev.match_by_geometry(model.doc["joints"], truths).items()
    client = TestClient(create_app(ApiSettings(), ModelHolder(model)))
    headers = {} if fresh else {"X-Obik-Stream": "held-out"}  # without a stream, each image set is a cold start
    values, latency = [], []
    for k in range(held.frames):
        answer = client.post("/v1/estimate", files=image_set_files(held, k), headers=headers).json()
        values.append(np.nan if answer["position"][i] is None else answer["position"][i])
        latency.append(answer["latency_ms"])
    return np.degrees(ev.value_error(truth.values, np.array(values))), latency


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[7, 8, 9], help="held-out seeds")
    args = ap.parse_args()
    results: dict[str, float | int | str] = {"trajectory": TRAJECTORY, "held_out_seeds": str(args.seeds)}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        model = learned_model(tmp)
        helds = [
            Dataset.open(record(Simulation.prepare(SimConfig(trajectory=TRAJECTORY, frames=12, seed=s)), tmp / f"h{s}"))
            for s in args.seeds
        ]
        doc = json.loads((helds[0].root / "ground_truth.json").read_text())
        (lift,) = [t for t in ev.truth_from_ground_truth(doc) if t.name == "shoulder_lift"]
        results["largest_step_deg"] = float(np.degrees(np.abs(np.diff(lift.values)).max()))
        for mode, fresh in (("followed", False), ("first", True)):
            runs = [posted(model, held, fresh) for held in helds]
            errors = np.concatenate([e for e, _ in runs])
            results[f"{mode}_error_deg_median"] = float(np.nanmedian(errors))
            results[f"{mode}_error_deg_p95"] = float(np.nanpercentile(errors, 95))
            results[f"{mode}_null_share"] = float(np.isnan(errors).mean())
            results[f"{mode}_latency_ms_median"] = float(np.median([x for _, lat in runs for x in lat]))
    emit("jumps", results)


if __name__ == "__main__":
    main()
