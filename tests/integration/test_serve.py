"""`obik serve --model DIR` through real uvicorn on 127.0.0.1."""

import signal
import subprocess
import sys
import urllib.request

import numpy as np
import pytest

from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from tests.conftest import free_port, keypoint_rows, post_json, wait_for
from tests.unit.structure.synthetic import Joint, chain

pytestmark = pytest.mark.integration


def _get(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=1) as r:
            return r.status
    except OSError:
        return 0


def test_serve_answers_keypoint_estimates(tmp_path):
    m = chain([Joint("revolute", (0, 1, 0), (0, 0, 0.15))])
    model = ModelStore(tmp_path / "model").save(build_model(learn(m.tracks), m.tracks, []))
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "serve", "--model", str(tmp_path / "model"), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        assert wait_for(lambda: _get(base + "/healthz") == 200, 30), (
            proc.stderr.read1().decode() if proc.poll() is not None else "no answer"
        )
        assert _get(base + "/readyz") == 200
        body = post_json(base + "/v1/estimate/keypoints", {"points": keypoint_rows(m.tracks.points[20])})
        assert body["model_version"] == model.version
        assert abs(abs(body["position"][0]) - abs(m.values[20, 0])) < np.deg2rad(0.5)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)


def test_serve_without_a_model_is_a_clear_error(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "serve", "--model", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "no model in" in r.stderr
