"""Learning runs on the bus: asking the simulator for one (``obik/sim/control``), reporting progress and failures
(``obik/run/status/<service>``) and following them until they are over."""

from __future__ import annotations

import contextlib
import logging
import queue
import time
from collections.abc import Iterator
from typing import Literal

import zenoh

from shared import codec, topics
from shared.messages import LearnRequest, RunStatus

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


def run_finished(status: RunStatus) -> bool:
    """A run is over once any service failed it or the structure service is done with it."""
    return status.state == "failed" or (status.service == "structure" and status.state == "done")


def request_run(session: zenoh.Session, request: LearnRequest, timeout_s: float = 10.0) -> str | None:
    """Send ``request`` (start or stop a run) to the simulator; None when it accepted, else its reason."""
    replies = list(session.get(topics.SIM_CONTROL, payload=codec.encode(request), timeout=timeout_s))
    if not replies:
        return "no simulator on the bus"
    if replies[0].ok is None:
        return replies[0].err.payload.to_string() if replies[0].err else "the simulator refused"
    return None


class RunFollower:
    """The run statuses on the bus from the moment it is made: make it before starting a run, so that no status
    of the run is missed; close it (``with``) when done."""

    def __init__(self, session: zenoh.Session) -> None:
        self._events: queue.Queue[RunStatus] = queue.Queue()
        self._sub = session.declare_subscriber(topics.RUN_STATUS_ALL, self._on_status)

    def _on_status(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(codec.CodecError):
            self._events.put(codec.decode(sample.payload.to_bytes(), RunStatus))

    def events(self, run_id: str, deadline_s: float) -> Iterator[RunStatus]:
        """The statuses of run ``run_id`` as they come, the last one finishing it (:func:`run_finished`);
        raises TimeoutError when the run is not over within ``deadline_s``."""
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            try:
                status = self._events.get(timeout=1.0)
            except queue.Empty:
                continue
            if status.run_id == run_id:
                yield status
                if run_finished(status):
                    return
        raise TimeoutError(f"run {run_id} is not over after {deadline_s:.0f} s")

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> RunFollower:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
