"""Estimate workers (issue 23, part 5): a Zenoh router on 127.0.0.1, two estimate worker processes
(``python -m services.api.worker``) and the api (``python -m services.api``, real uvicorn) sending them its image
sets (``API_ESTIMATE_WORKERS=bus``), each process with its own copy of a model learned from rendered images. The
streams share the workers and keep their accuracy; a worker killed under load loses no request; the image sets'
faults come back as the gateway's own answers; with no worker left the gateway estimates them itself."""

import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

from shared.bus import BusSettings, open_session
from tests.conftest import free_port, image_set_files, wait_for
from tests.integration.api_process import ApiProcess
from tests.unit.api.test_images import moving_joint

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STREAMS = ("s0", "s1", "s2", "s3")  # the worker ids below rank these two to each worker


class Worker:
    """``python -m services.api.worker`` named ``worker_id``, a client of the router at ``endpoint``."""

    def __init__(self, endpoint: str, model_dir, worker_id: str) -> None:
        env = {
            **os.environ,
            "API_MODEL_DIR": str(model_dir),
            "API_WORKER_ID": worker_id,
            "OBIK_ZENOH_CONNECT": f'["{endpoint}"]',
        }
        self.proc = subprocess.Popen([sys.executable, "-m", "services.api.worker"], env=env, stderr=subprocess.PIPE)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)


def _present(session, names: set[str]) -> bool:
    return names <= {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in session.liveliness().get("obik/service/*") if r.ok}


def test_two_workers_share_the_streams_and_take_over_a_killed_ones(tmp_path, image_model):
    ds, model, doc, model_dir = image_model
    i, truth, sign = moving_joint(model, doc)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for name in ("api", "w1", "w2"):
        shutil.copytree(model_dir, tmp_path / name)
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as router:
        workers = {w: Worker(endpoint, tmp_path / w, w) for w in ("w1", "w2")}
        api = ApiProcess(endpoint, tmp_path / "api", free_port(), API_ESTIMATE_WORKERS="bus", API_LIVE="false")
        try:
            assert wait_for(lambda: _present(router, {"estimator-w1", "estimator-w2", "api"}), 30)

            def post(k: int, stream: str | None, files=None) -> httpx.Response:
                headers = {} if stream is None else {"X-Obik-Stream": stream}
                files = image_set_files(ds, k) if files is None else files
                return httpx.post(api.url + "/v1/estimate", files=files, headers=headers, timeout=60)

            def error_deg(r: httpx.Response, k: int) -> float:
                assert r.status_code == 200, r.text
                value = r.json()["position"][i]
                return np.inf if value is None else float(np.degrees(abs(sign * value - truth.values[k])))

            def client(stream: str, frames) -> list[tuple[str, float]]:
                out = []
                for k in frames:
                    r = post(k, stream)
                    out.append((r.headers["X-Obik-Worker"], error_deg(r, k)))
                return out

            frames = list(range(1, ds.frames, 3))
            # the answers come back from the gateway after a wait for the workers' tokens: the first may be early
            assert wait_for(lambda: post(0, None).status_code == 200, 20)
            with ThreadPoolExecutor(len(STREAMS)) as pool:
                runs = dict(zip(STREAMS, pool.map(client, STREAMS, [frames] * len(STREAMS)), strict=True))
            by_stream = {s: {w for w, _ in run} for s, run in runs.items()}
            assert all(len(ws) == 1 for ws in by_stream.values()), by_stream  # a stream stays on its worker
            assert set.union(*by_stream.values()) == {"w1", "w2"}, by_stream  # and the streams share the workers
            for s, run in runs.items():
                e = np.array([err for _, err in run])
                assert np.isfinite(e).all() and np.median(e) < 0.5 and np.percentile(e, 95) < 2.0, (s, e)

            # a worker killed under load: every request is answered, by the other from then on. The victim is
            # stopped first, so that its streams' clients have image sets waiting on it when it is killed
            victim = next(iter(by_stream["s0"]))
            with ThreadPoolExecutor(len(STREAMS)) as pool:
                later = [pool.submit(client, s, frames[::-1]) for s in STREAMS]
                time.sleep(2.0)  # the load built up
                workers[victim].proc.send_signal(signal.SIGSTOP)
                time.sleep(1.0)
                workers[victim].kill()
                after = {s: f.result() for s, f in zip(STREAMS, later, strict=True)}
            for s, run in after.items():
                e = np.array([err for _, err in run])
                assert np.isfinite(e).all() and np.median(e) < 0.5, (s, e)
                assert run[-1][0] != victim, (s, run)  # the stream moved on, starting afresh on the other worker

            # an image set's faults are the gateway's answers, through the worker
            corrupt = {**image_set_files(ds, 3), f"rgb_{ds.cameras[0].id}": ("c.png", b"not a png", "image/png")}
            r = post(3, "s1", corrupt)
            assert r.status_code == 422 and ds.cameras[0].id in r.json()["detail"], r.text
            r = post(3, None, {"rgb_nocam": ("c.png", b"x", "image/png")})
            assert r.status_code == 422 and "nocam" in r.json()["detail"], r.text

            # no worker left: the gateway estimates the image sets itself
            survivor = "w2" if victim == "w1" else "w1"
            workers[survivor].kill()
            assert wait_for(lambda: not _present(router, {f"estimator-{survivor}"}), 10)
            for k in frames[:4]:
                r = post(k, "s1")
                assert "X-Obik-Worker" not in r.headers and error_deg(r, k) < 0.5, r.text
        finally:
            api.stop()
            for w in workers.values():
                if w.proc.poll() is None:
                    w.proc.send_signal(signal.SIGTERM)
                    assert w.proc.wait(timeout=20) == 0
