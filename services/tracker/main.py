"""Composition root of the tracker service: subscribes to ``obik/sim/frames``, publishes each run's track set
on ``obik/tracker/tracks`` and run status on ``obik/run/status/tracker``; with ``TRACKER_MECHANISM``, the same
keys under ``obik/<mechanism>/``."""

from __future__ import annotations

from services.tracker.service import TrackerService
from services.tracker.settings import TrackerSettings
from shared.bus import BusSettings
from shared.service import configure_logging, read_settings, run_service


def main() -> int:
    if (settings := read_settings("tracker", TrackerSettings)) is None:
        return 2
    configure_logging(settings.log_level)
    return run_service(
        "tracker", BusSettings(), lambda session, stop: TrackerService(session, settings, stop), settings.keys
    )
