"""Composition root of the sim service."""

from __future__ import annotations

from services.sim.settings import SimSettings
from shared.bus import BusSettings
from shared.service import configure_logging, run_service


def main() -> int:
    settings = SimSettings()
    configure_logging(settings.log_level)
    return run_service("sim", BusSettings(), lambda _session, _stop: None)
