"""Composition root of the sim service: answers ``obik/sim/control`` (start / stop a learning run) and
``obik/sim/rig``, publishes frame sets on ``obik/sim/frames`` and run status on ``obik/run/status/sim``; with
``SIM_LIVE``, also renders the mechanism continuously on ``obik/sim/live`` and answers ``obik/sim/command``; with
``SIM_MECHANISM``, the same keys under ``obik/<mechanism>/``."""

from __future__ import annotations

import os

import zenoh

from shared.bus import BusSettings
from shared.service import Both, Closeable, Stop, configure_logging, read_settings, run_service


def main() -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.sim.live_service import LiveSim
    from services.sim.service import SimService
    from services.sim.settings import SimSettings

    if (settings := read_settings("sim", SimSettings)) is None:
        return 2
    configure_logging(settings.log_level)

    def start(session: zenoh.Session, stop: Stop) -> Closeable:
        runs = SimService(session, settings)
        return Both(runs, LiveSim(session, settings, stop)) if settings.live else runs

    return run_service("sim", BusSettings(), start, settings.keys)
