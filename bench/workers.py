"""Estimate workers benchmark (issue 23, part 5): 4 clients, each on its own stream posting a held-out UR5 sequence
in order (3 cameras, 640x480 PNG), against the api (``python -m services.api``, real uvicorn on 127.0.0.1)
estimating the image sets itself (``API_ESTIMATE_WORKERS=here``) and sending them to 1 and to 2 estimate workers
(``python -m services.api.worker``) over a Zenoh router, one setting after the other in one run: estimates per
second, latency p50/p95 (server side), the held-out joint error. Then, with 2 workers, one killed (SIGKILL) while
the clients post: the requests that failed (none should: those it held go to the other). On one host of 2 cores
the cores bound every setting alike; ``--pin`` puts each worker on a core of its own, as if on a host of one
core, to show that 2 workers take twice 1 worker's load.

Run: ``python -m bench.workers --model DIR --held DIR`` (a model with its reference images, e.g.
``.obik/demo/api-model`` of ``make demo``, and a held-out recording of the same scene, ``.obik/demo/held_out``)."""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np

from bench.api import joint_errors_deg, ready
from bench.report import emit
from services.structure.store import ModelStore
from shared.bus import BusSettings, alive_services, open_session
from shared.dataset import Dataset
from tests.conftest import free_port, image_set_files, wait_for

CLIENTS = 4


@contextmanager
def _stack(
    tmp: Path, model_dir: Path, workers: int, pin: bool = False
) -> Iterator[tuple[str, dict[str, subprocess.Popen]]]:
    """A router, ``workers`` estimate workers and the api (estimating itself without workers), each with its own
    copy of the model; yields the api's URL and the workers' processes by id. ``pin``: worker i runs on core i
    alone (``taskset``), as if each were a host of one core."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "OBIK_ZENOH_CONNECT": f'["{endpoint}"]', "API_LIVE": "false"}
    procs: dict[str, subprocess.Popen] = {}

    def spawn(name: str, module: str, core: int | None = None, **extra: str) -> subprocess.Popen:
        if "API_MODEL_DIR" in extra:
            shutil.copytree(model_dir, extra["API_MODEL_DIR"])
        log = open(tmp / f"{name}.log", "w")  # noqa: SIM115 - the process's, closed with it
        cmd = [sys.executable, "-m", module]
        if core is not None:
            cmd = ["taskset", "-c", str(core), *cmd]
        procs[name] = subprocess.Popen(cmd, env={**env, **extra}, stdout=log, stderr=log)
        return procs[name]

    spawn("router", "shared.router", OBIK_ZENOH_LISTEN=f'["{endpoint}"]')
    ids = [f"w{i + 1}" for i in range(workers)]
    for n, w in enumerate(ids):
        core = n % (os.cpu_count() or 1) if pin else None
        spawn(w, "services.api.worker", core, API_MODEL_DIR=str(tmp / w), API_WORKER_ID=w)
    port = free_port()
    mode = "bus" if workers else "here"
    spawn("api", "services.api", API_MODEL_DIR=str(tmp / "api"), API_PORT=str(port), API_ESTIMATE_WORKERS=mode)
    api = f"http://127.0.0.1:{port}"
    try:
        if not wait_for(lambda: ready(api), 60):
            raise RuntimeError(f"the api did not come up on {api}")
        with open_session(BusSettings(mode="client", connect=[endpoint])) as session:
            wanted = {f"estimator-{w}" for w in ids} | {"api"}
            if not wait_for(lambda: wanted <= set(alive_services(session)), 60):
                raise RuntimeError(f"not on the bus: {wanted - set(alive_services(session))}")
        time.sleep(1.0)  # the api's pool sees the workers' tokens
        yield api, {w: procs[w] for w in ids}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        shutil.rmtree(tmp / "api", ignore_errors=True)
        for w in ids:
            shutil.rmtree(tmp / w, ignore_errors=True)


def _load(
    api: str, held: Dataset, frames: int, kill: subprocess.Popen | None = None
) -> tuple[list[list[dict | None]], float]:
    """Every client posting the held-out sequence's first ``frames`` on its own stream: by client, the answer to
    each image set (None where the request failed), and the wall time. ``kill``: a process killed once a third of
    them are answered."""
    files = [image_set_files(held, k) for k in range(frames)]
    answers: list[list[dict | None]] = [[] for _ in range(CLIENTS)]

    def client(i: int) -> None:
        with httpx.Client(timeout=60) as c:
            for k in range(frames):
                r = c.post(api + "/v1/estimate", files=files[k], headers={"X-Obik-Stream": f"client-{i}"})
                answers[i].append(r.json() if r.status_code == 200 else None)

    t = time.perf_counter()
    with ThreadPoolExecutor(CLIENTS) as pool:
        jobs = [pool.submit(client, i) for i in range(CLIENTS)]
        if kill is not None:
            wait_for(lambda: sum(len(a) for a in answers) >= CLIENTS * frames // 3, 600, interval_s=0.05)
            kill.send_signal(signal.SIGKILL)
        for job in jobs:
            job.result()
    return answers, time.perf_counter() - t


def _scored(model, held: Dataset, answers: list[list[dict | None]], wall_s: float) -> dict:
    ok = [a for run in answers for a in run if a is not None]
    errors = []
    for run in answers:
        frames = [k for k, a in enumerate(run) if a is not None]
        if frames:
            errors.append(joint_errors_deg(model, held, [run[k] for k in frames], frames)[1].ravel())
    return {
        "estimates_per_s": len(ok) / wall_s,
        "latency_ms_p50": statistics.median(a["latency_ms"] for a in ok),
        "latency_ms_p95": float(np.percentile([a["latency_ms"] for a in ok], 95)),
        "held_out_joint_error_deg_median": float(np.nanmedian(np.concatenate(errors))),
        "held_out_joint_error_deg_p95": float(np.nanpercentile(np.concatenate(errors), 95)),
        "failed_requests": sum(a is None for run in answers for a in run),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="a model directory with reference images")
    parser.add_argument("--held", type=Path, required=True, help="a held-out recording of the model's scene")
    parser.add_argument("--frames", type=int, default=40, help="the held-out sequence's first frames posted")
    parser.add_argument("--pin", action="store_true", help="each worker on one core of its own (taskset)")
    args = parser.parse_args()
    model, held = ModelStore(args.model).load(), Dataset.open(args.held)
    frames = min(args.frames, held.frames)
    results: dict[str, float | int | str | bool] = {
        "cameras": len(held.cameras),
        "clients": CLIENTS,
        "frames": frames,
        "workers_pinned_one_core_each": args.pin,
    }
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for workers, name in ((0, "here"), (1, "1_worker"), (2, "2_workers")):
            with _stack(tmp, args.model, workers, args.pin) as (api, _):
                scored = _scored(model, held, *_load(api, held, frames))
            results |= {f"{name}_{key}": value for key, value in scored.items()}
        with _stack(tmp, args.model, 2, args.pin) as (api, procs):
            answers, wall_s = _load(api, held, frames, kill=procs["w1"])
        results |= {f"2_workers_one_killed_{k}": v for k, v in _scored(model, held, answers, wall_s).items()}
    emit("workers", results)


if __name__ == "__main__":
    main()
