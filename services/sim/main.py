"""Composition root of the sim service: answers ``obik/sim/control`` (start / stop a learning run) and
``obik/sim/rig``, publishes frame sets on ``obik/sim/frames`` and run status on ``obik/run/status/sim``."""

from __future__ import annotations

import os

from shared.bus import BusSettings
from shared.service import configure_logging, run_service


def main() -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.sim.service import SimService
    from services.sim.settings import SimSettings

    settings = SimSettings()
    configure_logging(settings.log_level)
    return run_service("sim", BusSettings(), lambda session, _stop: SimService(session, settings))
