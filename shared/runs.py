"""Reporting the progress and failures of learning runs on the bus (``obik/run/status/<service>``)."""

from __future__ import annotations

import logging
from typing import Literal

import zenoh

from shared import codec, topics
from shared.messages import RunStatus

log = logging.getLogger(__name__)


class StatusReporter:
    """Publishes :class:`RunStatus` messages of one service, reliably (they are small and rare)."""

    def __init__(self, session: zenoh.Session, service: str) -> None:
        self.service = service
        self._pub = session.declare_publisher(
            topics.run_status(service),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )

    def __call__(self, run_id: str, state: Literal["running", "done", "failed"], stage: str, message: str = "") -> None:
        log.info("run %s: %s %s %s", run_id, state, stage, message)
        self._pub.put(
            codec.encode(RunStatus(run_id=run_id, service=self.service, state=state, stage=stage, message=message))
        )

    def close(self) -> None:
        self._pub.undeclare()
