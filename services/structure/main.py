"""Composition root of the structure service."""

from __future__ import annotations

from services.structure.settings import StructureSettings
from shared.bus import BusSettings
from shared.service import configure_logging, run_service


def main() -> int:
    settings = StructureSettings()
    configure_logging(settings.log_level)
    return run_service("structure", BusSettings(), lambda _session, _stop: None)
