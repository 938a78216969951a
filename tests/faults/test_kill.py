"""kill -9 of a service mid-run (issue 26, item 4), on the local stack with real processes: the run fails within
seconds, naming the service, instead of leaving the gateway "learning" (and 409 on /v1/learn) forever."""

import json
import os
import signal
import urllib.request

import httpx
import pytest

from services import stack
from tests.conftest import free_port, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _model(api: str) -> dict:
    try:
        with urllib.request.urlopen(api + "/v1/model", timeout=5) as r:
            return json.loads(r.read())
    except OSError:
        return {}


def test_a_tracker_killed_mid_run_fails_the_run(tmp_path):
    cfg = stack.StackConfig(run_dir=tmp_path / "run", port=free_port())
    port = free_port()
    env = {
        "SIM_WIDTH": "320",
        "SIM_HEIGHT": "240",
        "API_PORT": str(port),
        "API_MODEL_DIR": str(tmp_path / "api"),
        "STRUCTURE_MODEL_DIR": str(tmp_path / "model"),
        "TRACKER_WORK_DIR": str(tmp_path / "runs"),
    }
    api = f"http://127.0.0.1:{port}"
    pids = stack.up(cfg, env)
    try:
        r = httpx.post(api + "/v1/learn", json={"frames": 400, "static_frames": 10}, timeout=30)
        assert r.status_code == 202, r.text
        run_id = r.json()["run_id"]
        assert wait_for(lambda: _model(api).get("run", {}).get("service") == "tracker", 60), _model(api)
        os.kill(pids["tracker"], signal.SIGKILL)
        assert wait_for(lambda: _model(api).get("state") == "none", 15), _model(api)
        failure = _model(api)["last_failure"]
        assert failure["run_id"] == run_id and "tracker service left the bus" in failure["message"]
        # the simulator was told to stop the failed run: a new one may start within seconds (no 409 for ever)
        start = lambda: httpx.post(api + "/v1/learn", json={"frames": 10, "static_frames": 5}, timeout=30)  # noqa: E731
        assert wait_for(lambda: start().status_code == 202, 15, interval_s=1.0)
    finally:
        stack.down(cfg)
