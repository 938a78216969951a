"""Composition root of the tracker service."""

from __future__ import annotations

from services.tracker.settings import TrackerSettings
from shared.bus import BusSettings
from shared.service import configure_logging, run_service


def main() -> int:
    settings = TrackerSettings()
    configure_logging(settings.log_level)
    return run_service("tracker", BusSettings(), lambda _session, _stop: None)
