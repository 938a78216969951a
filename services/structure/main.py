"""Composition root of the structure service: subscribes to ``obik/tracker/tracks``, publishes the model on
``obik/model`` (late joiners get it), answers ``obik/model/latest``, reports on ``obik/run/status/structure``."""

from __future__ import annotations

from services.structure.service import StructureService
from services.structure.settings import StructureSettings
from shared.bus import BusSettings
from shared.service import configure_logging, run_service


def main() -> int:
    settings = StructureSettings()
    configure_logging(settings.log_level)
    return run_service("structure", BusSettings(), lambda session, stop: StructureService(session, settings, stop))
