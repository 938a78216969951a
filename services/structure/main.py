"""Composition root of the structure service: subscribes to ``obik/tracker/tracks``, publishes the model on
``obik/model`` (late joiners get it), answers ``obik/model/latest``, reports on ``obik/run/status/structure``;
with ``STRUCTURE_MECHANISM``, the same keys under ``obik/<mechanism>/``."""

from __future__ import annotations

from services.structure.service import StructureService
from services.structure.settings import StructureSettings
from shared.bus import BusSettings
from shared.service import configure_logging, read_settings, run_service


def main() -> int:
    if (settings := read_settings("structure", StructureSettings)) is None:
        return 2
    configure_logging(settings.log_level)
    return run_service(
        "structure", BusSettings(), lambda session, stop: StructureService(session, settings, stop), settings.keys
    )
