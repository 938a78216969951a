"""Learning runs on the bus: asking the simulator for one (``obik/sim/control``), reporting progress and failures
(``obik/run/status/<service>``), following them until they are over, and the book of runs a gateway keeps
(:class:`RunBook`: statuses taken only from the service whose stage it is, runs timed out per stage, a run failed
when the service of its stage leaves the bus).

A run passes through :data:`STAGES` in order; each stage's service reports ``running`` while it works and ``done``
when it hands on, and any of them may fail the run."""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

import zenoh

from shared import codec, topics
from shared.messages import LearnRequest, RunStatus

log = logging.getLogger(__name__)


class StatusReporter:
    """Publishes :class:`RunStatus` messages of one service, reliably (they are small and rare)."""

    def __init__(self, session: zenoh.Session, service: str, keys: topics.Keys = topics.DEFAULT) -> None:
        self.service = service
        self._pub = session.declare_publisher(
            keys.run_status(service),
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


STAGES = ("sim", "tracker", "structure")  # the services a learning run passes through, in order
REQUESTER = "api"  # the service name of a run's "requested" status, before the first stage says anything


def run_finished(status: RunStatus) -> bool:
    """A run is over once any service failed it or the last stage is done with it."""
    return status.state == "failed" or (status.service == STAGES[-1] and status.state == "done")


def stage_owner(status: RunStatus) -> str | None:
    """The service whose turn it is after ``status``: the one that reported it while it works, the next stage once
    it is done (the first stage after the request); None once the run is finished."""
    if run_finished(status):
        return None
    if status.service == REQUESTER:
        return STAGES[0]
    if status.state == "done":
        return STAGES[STAGES.index(status.service) + 1]
    return status.service


@dataclass(frozen=True)
class Entry:
    status: RunStatus
    at: float  # time.monotonic() of its arrival


class RunBook:
    """The runs a gateway follows, pure (no bus; times passed in, ``time.monotonic()`` seconds). A status is taken
    only from a known stage's service that is on the bus, for a run it may report on: the stage whose turn it is,
    or a later one; a run whose stage's service says nothing for longer than that stage's timeout (``timeouts_s``
    by service name; the requester's is how long the first stage may take to start) fails, and so does one whose
    stage's service leaves the bus. Thread-safe."""

    def __init__(self, timeouts_s: Mapping[str, float]) -> None:
        self.timeouts_s = dict(timeouts_s)
        self._runs: dict[str, Entry] = {}
        self._alive: set[str] = set()
        self._lock = threading.Lock()

    def service_up(self, name: str) -> None:
        with self._lock:
            self._alive.add(name)

    def service_gone(self, name: str, now: float) -> list[str]:
        """Service ``name`` left the bus: every unfinished run whose stage it has fails; returns their ids."""
        failed = []
        with self._lock:
            self._alive.discard(name)
            for run_id, e in list(self._runs.items()):
                if stage_owner(e.status) == name:
                    self._fail(run_id, name, "lost", f"the {name} service left the bus during the run", now)
                    failed.append(run_id)
        return failed

    def requested(self, run_id: str, now: float) -> None:
        """A run this gateway asked for: recorded as requested unless its first stage spoke already."""
        with self._lock:
            if run_id not in self._runs:
                self._runs[run_id] = Entry(RunStatus(run_id, REQUESTER, "running", "requested"), now)
                self._forget()

    def take(self, status: RunStatus, now: float) -> str | None:
        """Record ``status``; None when taken (or moot: an earlier stage's progress once a later one spoke), else why
        it was refused."""
        if status.service not in STAGES:
            return f"{status.service!r} is not a stage of a run"
        with self._lock:
            if status.service not in self._alive:
                return f"the {status.service} service is not on the bus"
            e = self._runs.get(status.run_id)
            if e is not None:
                owner = stage_owner(e.status)
                if owner is None:
                    return f"run {status.run_id} is over"
                if STAGES.index(status.service) < STAGES.index(owner) and status.state != "failed":
                    return None  # an earlier stage's word after the run moved on (the sim done while tracking)
            self._runs[status.run_id] = Entry(status, now)
            self._forget()
        return None

    def _forget(self, keep: int = 64) -> None:
        """Drop the oldest finished runs beyond ``keep`` runs."""
        finished = sorted((e.at, r) for r, e in self._runs.items() if run_finished(e.status))
        for _, run_id in finished[: max(len(self._runs) - keep, 0)]:
            del self._runs[run_id]

    def expire(self, now: float) -> list[str]:
        """Fail the runs whose stage's service has said nothing for longer than the stage's timeout; returns
        their ids."""
        failed = []
        with self._lock:
            for run_id, e in list(self._runs.items()):
                owner = stage_owner(e.status)
                if owner is None:
                    continue
                limit = self.timeouts_s.get(REQUESTER if e.status.service == REQUESTER else owner, 0.0)
                if limit > 0 and now - e.at > limit:
                    why = f"no word from the {owner} service for {limit:.0f} s (stage {e.status.stage})"
                    self._fail(run_id, owner, "timeout", why, now)
                    failed.append(run_id)
        return failed

    def _fail(self, run_id: str, service: str, stage: str, why: str, now: float) -> None:
        self._runs[run_id] = Entry(RunStatus(run_id, service, "failed", stage, why), now)

    def learning(self) -> RunStatus | None:
        """The status of a run in progress, if any (call :meth:`expire` first to fail those timed out)."""
        with self._lock:
            live = [e.status for e in self._runs.values() if not run_finished(e.status)]
        return live[-1] if live else None

    def last_failure(self) -> RunStatus | None:
        with self._lock:
            failed = [e for e in self._runs.values() if e.status.state == "failed"]
        return max(failed, key=lambda e: e.at).status if failed else None


def request_run(
    session: zenoh.Session, request: LearnRequest, timeout_s: float = 10.0, keys: topics.Keys = topics.DEFAULT
) -> str | None:
    """Send ``request`` (start or stop a run) to the simulator (``keys``' mechanism's); None when it accepted, else
    its reason."""
    replies = list(session.get(keys.sim_control, payload=codec.encode(request), timeout=timeout_s))
    if not replies:
        return "no simulator on the bus"
    if replies[0].ok is None:
        return replies[0].err.payload.to_string() if replies[0].err else "the simulator refused"
    return None


class RunFollower:
    """The run statuses on the bus from the moment it is made: make it before starting a run, so that no status
    of the run is missed; close it (``with``) when done."""

    def __init__(self, session: zenoh.Session, keys: topics.Keys = topics.DEFAULT) -> None:
        self._events: queue.Queue[RunStatus] = queue.Queue()
        self._sub = session.declare_subscriber(keys.run_status_all, self._on_status)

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
