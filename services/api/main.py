"""Composition root of the api service: the gateway on ``API_HOST:API_PORT`` through uvicorn, the latest model
from ``obik/model`` (persisted under ``API_MODEL_DIR``), estimates published on ``obik/joints``."""

from __future__ import annotations

import threading
import time

import uvicorn
import zenoh

from services.api.app import create_app
from services.api.bus import GatewayBus, load_persisted
from services.api.gateway import ModelHolder
from services.api.settings import ApiSettings
from shared.bus import BusSettings
from shared.service import configure_logging, run_service

STARTUP_S = 10.0


class _Gateway:
    def __init__(self, session: zenoh.Session, settings: ApiSettings) -> None:
        holder = ModelHolder()
        load_persisted(settings.model_dir, holder)
        self.bus = GatewayBus(session, holder, settings.model_dir)
        app = create_app(settings, holder, self.bus)
        self.server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, name="uvicorn", daemon=True)
        self.thread.start()
        deadline = time.monotonic() + STARTUP_S
        while not self.server.started and self.thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not self.server.started:
            self.bus.close()
            raise RuntimeError(f"the gateway cannot serve on {settings.host}:{settings.port} (is the port in use?)")

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
        self.bus.close()


def main() -> int:
    settings = ApiSettings()
    configure_logging(settings.log_level)
    return run_service("api", BusSettings(), lambda session, _stop: _Gateway(session, settings))
