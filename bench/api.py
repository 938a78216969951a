"""Gateway benchmark: server-side latency of ``POST /v1/estimate`` for 3 cameras at 640x480 (PNG), one client
posting a held-out sequence in order, and estimates per second with 4 concurrent clients (each on its own
connection, together posting the sequence twice, in order), against
``obik serve`` (its own process, real uvicorn on 127.0.0.1; the clients do not share its interpreter). Also the
joint error of those estimates against the simulator's ground truth, and cold starts: ``COLD_SETS`` image sets
of configurations drawn at random within the model's learned joint ranges, each posted alone without a stream,
with the share in which every body was found, their joint errors and latency.
Run: ``python -m bench.api`` (records and learns a UR5 multisine model first)."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import httpx
import numpy as np

from bench.report import emit
from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset, depth_to_mm
from tests.conftest import free_port, image_set_files, wait_for

STREAM = {"X-Obik-Stream": "held-out"}  # the clients post one stream of image sets (without it: cold starts)


COLD_SETS = 100  # image sets, each estimated alone


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        ds = Dataset.open(record(Simulation.prepare(SimConfig(frames=150, seed=1)), tmp / "learn"))
        tracks = track_dataset(ds, TrackConfig())
        reference = {c.id: (ds.rgb(c.id, 0), depth_to_mm(np.nan_to_num(ds.depth(c.id, 0)))) for c in ds.cameras}
        model = ModelStore(tmp / "model").save(build_model(learn(tracks), tracks, list(ds.cameras), reference))
        held = Dataset.open(record(Simulation.prepare(SimConfig(frames=40, seed=2)), tmp / "held"))
        cold = Dataset.open(record(_within_ranges(model, ds, COLD_SETS, seed=3), tmp / "cold"))
        port = free_port()
        serve = [sys.executable, "-m", "services.cli", "serve", "--model", str(tmp / "model"), "--port", str(port)]
        server = subprocess.Popen(serve)
        try:
            measured = _measure(f"http://127.0.0.1:{port}", model, held)
            measured |= _cold_starts(f"http://127.0.0.1:{port}", model, cold)
        finally:
            server.terminate()
            server.wait(timeout=10)
    emit("api", {"cameras": 3, "image": "640x480 png", **measured})


def ready(api: str) -> bool:
    try:
        return httpx.get(api + "/readyz", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def _measure(api: str, model, held: Dataset) -> dict:
    if not wait_for(lambda: ready(api), 60):
        raise RuntimeError(f"obik serve did not come up on {api}")
    url = api + "/v1/estimate"
    files = [image_set_files(held, k) for k in range(held.frames)]
    with httpx.Client(timeout=30) as client:
        answers = [client.post(url, files=f, headers=STREAM).json() for f in files]
    latency = [a["latency_ms"] for a in answers]
    matched, errors = joint_errors_deg(model, held, answers)

    def client(i: int, clients: int = 4, rounds: int = 2) -> None:
        """One of the clients, each on its own connection (as a controller keeps one), posting every
        ``clients``-th image set of the held-out sequence: together one stream of image sets, in order."""
        with httpx.Client(timeout=30) as c:
            for k in range(i, rounds * held.frames, clients):
                c.post(url, files=files[k % held.frames], headers=STREAM).raise_for_status()

    t = time.perf_counter()
    with ThreadPoolExecutor(4) as pool:
        list(pool.map(client, range(4)))
    rate = 2 * held.frames / (time.perf_counter() - t)
    decode = []
    for f in files:
        t = time.perf_counter()
        for _file, data, _type in f.values():
            cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        decode.append(1000 * (time.perf_counter() - t))
    return {
        "latency_ms_p50": statistics.median(latency),
        "decode_ms_median": statistics.median(decode),  # the floor: decoding an image set's PNGs, nothing else
        "latency_ms_p95": float(np.percentile(latency, 95)),
        "estimates_per_s_4_clients": rate,
        "joints_matched": matched,
        "held_out_joint_error_deg_median": float(np.nanmedian(errors)),
        "held_out_joint_error_deg_p95": float(np.nanpercentile(errors, 95)),
        "held_out_not_estimated_share": float(np.isnan(errors).mean()),
    }


def joint_errors_deg(
    model, ds: Dataset, answers: list[dict], frames: Sequence[int] | None = None
) -> tuple[int, np.ndarray]:
    """How many of the model's joints stand for true ones of ``ds``, and the errors (T, M) in degrees (NaN where
    null) of ``answers`` to ``ds``'s image sets of ``frames`` (default all) over those M joints (one column of NaN
    where none does)."""
    truths = ev.truth_from_ground_truth(json.loads((ds.root / "ground_truth.json").read_text()))
    matched = ev.match_by_geometry(model.doc["joints"], truths)
    est = np.array([[np.nan if v is None else v for v in a["position"]] for a in answers])
    at = list(frames if frames is not None else range(ds.frames))
    columns = [np.degrees(ev.value_error(t.values[at], est[:, i])) for i, t in matched.items()]
    return len(matched), np.stack(columns, axis=1) if columns else np.full((len(answers), 1), np.nan)


def _within_ranges(model, learned: Dataset, n: int, seed: int) -> Simulation:
    """A simulation of ``n`` configurations after the reference one (frame 0, the truth's zero), each joint the
    model learned drawn uniformly within its learned range (the others at the reference), one per frame."""
    sim = Simulation.prepare(SimConfig(frames=n + 1, seed=seed))
    doc = json.loads((learned.root / "ground_truth.json").read_text())
    names = [j["name"] for j in doc["joints"]]
    home, rng = np.asarray(doc["qpos"][0]), np.random.default_rng(seed)
    qpos = np.repeat(home[None], n + 1, 0)
    for i, truth in ev.match_by_geometry(model.doc["joints"], ev.truth_from_ground_truth(doc)).items():
        lo, hi = model.doc["joints"][i]["range"]
        sign = 1.0 if np.dot(model.doc["joints"][i]["axis"], truth.axis) >= 0 else -1.0
        qpos[1:, names.index(truth.name)] += sign * rng.uniform(lo, hi, n)
    return Simulation(sim.scene, sim.cameras, qpos, sim.config, sim.motions)


def _cold_starts(api: str, model, cold: Dataset) -> dict:
    """Each image set of ``cold`` but the reference one (frame 0) posted alone, without a stream: estimated from
    itself, nothing followed. Errors over the matched joints' values given; the share of null values beside."""
    with httpx.Client(timeout=60) as client:
        answers = [
            client.post(api + "/v1/estimate", files=image_set_files(cold, k)).json() for k in range(1, cold.frames)
        ]
    _, errors = joint_errors_deg(model, cold, answers, frames=range(1, cold.frames))
    return {
        "cold_start_image_sets": len(answers),
        "cold_start_all_bodies_found_share": float(np.mean([all(a["bodies_found"].values()) for a in answers])),
        "cold_start_not_estimated_share": float(np.isnan(errors).mean()),
        "cold_start_joint_error_deg_median": float(np.nanmedian(errors)),
        "cold_start_joint_error_deg_p95": float(np.nanpercentile(errors, 95)),  # of the values given
        "cold_start_latency_ms_p50": statistics.median(a["latency_ms"] for a in answers),
    }


if __name__ == "__main__":
    main()
