"""The common life cycle of an obik service process: join the bus, announce presence, run until SIGTERM or
SIGINT, close cleanly. Each service's ``main()`` builds its settings and handlers and hands them to
:func:`run_service`; nothing happens at import time."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from typing import Any, Protocol

import zenoh

from shared.bus import BusSettings, declare_presence, open_session

log = logging.getLogger(__name__)


class Closeable(Protocol):
    def close(self) -> None: ...


Start = Callable[[zenoh.Session, threading.Event], Closeable | None]


def drain(channel: Any, stop: threading.Event, handle: Callable[[zenoh.Sample], None], poll_s: float = 0.05) -> None:
    """Hand each sample of a subscriber's FIFO ``channel`` to ``handle`` until ``stop`` is set: the worker-thread
    side of a subscriber whose work must not run in the Zenoh callback."""
    while not stop.is_set():
        sample = channel.try_recv()
        if sample is None:
            stop.wait(poll_s)
        else:
            handle(sample)


def _open_when_reachable(bus: BusSettings, stop: threading.Event, retry_ms: int = 2000) -> zenoh.Session | None:
    """Open the session; a client told to wait for its router (``connect_timeout_ms`` -1) tries in short rounds,
    so that a signal still stops it while the router is down. None when stopped first."""
    if bus.mode != "client" or bus.connect_timeout_ms >= 0:
        return open_session(bus)
    rounds = bus.model_copy(update={"connect_timeout_ms": retry_ms})
    waited = False
    while not stop.is_set():
        try:
            return open_session(rounds)
        except Exception:  # zenoh raises a bare ZError when no router answers in time
            if not waited:
                log.info("waiting for a router at %s", ", ".join(bus.connect))
                waited = True
    return None


def configure_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_service(name: str, bus: BusSettings, start: Start) -> int:
    """Run service ``name``: open the session, declare ``obik/service/<name>``, call ``start(session, stop)``
    (which declares the service's subscribers and queryables and may return something to close), then wait
    for a signal. Returns the process exit code."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("%s: received %s, stopping", name, signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    session = _open_when_reachable(bus, stop)
    if session is None:
        log.info("%s: stopped before the bus answered", name)
        return 0
    with session:
        handle = start(session, stop)
        token = declare_presence(session, name)
        log.info("%s: up (%s %s)", name, bus.mode, ",".join(bus.connect or bus.listen))
        stop.wait()
        token.undeclare()
        if handle is not None:
            handle.close()
    log.info("%s: stopped", name)
    return 0
