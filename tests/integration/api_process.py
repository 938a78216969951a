"""The api service as its own process (``python -m services.api``) on 127.0.0.1, for the integration tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import httpx

from tests.conftest import wait_for


class ApiProcess:
    """``python -m services.api`` on 127.0.0.1:``port``, a client of the router at ``endpoint``, its models in
    ``model_dir``, with the api ``settings`` (environment variables) besides; up once ``/healthz`` answers."""

    def __init__(self, endpoint: str, model_dir, port: int, **settings: str) -> None:
        env = {
            **os.environ,
            "API_PORT": str(port),
            "API_MODEL_DIR": str(model_dir),
            "API_REGISTRY_TIMEOUT_S": "3",
            "OBIK_ZENOH_CONNECT": f'["{endpoint}"]',
            **settings,
        }
        self.url = f"http://127.0.0.1:{port}"
        self.proc = subprocess.Popen([sys.executable, "-m", "services.api"], env=env, stderr=subprocess.PIPE)
        assert wait_for(lambda: self.status("/healthz") == 200, 60), self.proc.poll()

    def status(self, path: str) -> int:
        try:
            return httpx.get(self.url + path, timeout=2).status_code
        except httpx.HTTPError:
            return 0

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        assert self.proc.wait(timeout=20) == 0
