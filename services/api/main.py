"""Composition root of the api service."""

from __future__ import annotations

from services.api.settings import ApiSettings
from shared.bus import BusSettings
from shared.service import configure_logging, run_service


def main() -> int:
    settings = ApiSettings()
    configure_logging(settings.log_level)
    return run_service("api", BusSettings(), lambda _session, _stop: None)
