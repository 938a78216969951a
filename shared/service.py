"""The common life cycle of an obik service process: join the bus, announce presence, run until SIGTERM or
SIGINT, close cleanly. Each service's ``main()`` builds its settings and handlers and hands them to
:func:`run_service`; nothing happens at import time.

Handlers of bus samples are :func:`guarded`: a sample a handler cannot take is logged with its key and the
reason, counted, and skipped; the handler goes on with the next. Worker threads are started with :func:`spawn`:
one that dies anyway fails the service (:class:`Stop`), which then leaves the bus, taking its presence token and
so its healthcheck with it, and exits with status 1 (the supervisor restarts it)."""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any, Protocol, TypeVar

import zenoh
from pydantic import ValidationError, field_validator
from pydantic_settings import BaseSettings

from shared import topics
from shared.bus import BusSettings, declare_presence, open_session

log = logging.getLogger(__name__)


class Closeable(Protocol):
    def close(self) -> None: ...


class Stop(threading.Event):
    """The stop signal of a service process: set on SIGTERM or SIGINT, or by :meth:`fail` when a worker died."""

    def __init__(self) -> None:
        super().__init__()
        self.failure: str | None = None

    def fail(self, why: str) -> None:
        self.failure = why
        self.set()


Start = Callable[[zenoh.Session, Stop], Closeable | None]


class Both:
    """Two parts of one service, closed in reverse order."""

    def __init__(self, first: Closeable, second: Closeable) -> None:
        self.first, self.second = first, second

    def close(self) -> None:
        self.second.close()
        self.first.close()


class Rejections:
    """Counts of bus samples that handlers refused, by key expression (thread-safe); ``on_reject`` (optional) is
    told each one too, e.g. to count it in a metric."""

    def __init__(self, on_reject: Callable[[str], None] | None = None) -> None:
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._on_reject = on_reject

    def add(self, key: str) -> None:
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + 1
        if self._on_reject is not None:
            self._on_reject(key)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


Received = TypeVar("Received", zenoh.Sample, zenoh.Query)


def guarded(handle: Callable[[Received], None], rejections: Rejections | None = None) -> Callable[[Received], None]:
    """``handle`` that survives any sample (or query): an exception is logged with the key and the reason, counted
    in ``rejections``, and the sample skipped."""

    def run(sample: Received) -> None:
        try:
            handle(sample)
        except Exception as exc:  # one bad sample must not stop the handler: it is logged, counted and skipped
            key = str(sample.key_expr)
            log.warning("skipped a sample on %s: %s: %s", key, type(exc).__name__, exc)
            if rejections is not None:
                rejections.add(key)

    return run


def spawn(name: str, target: Callable[[], None], stop: Stop) -> threading.Thread:
    """Start worker thread ``name`` running ``target`` until ``stop`` is set; should it raise or return before,
    the service fails (``stop.fail``)."""

    def run() -> None:
        try:
            target()
        except BaseException as exc:
            log.critical("worker %s died: %s: %s", name, type(exc).__name__, exc, exc_info=True)
            stop.fail(f"worker {name} died: {type(exc).__name__}: {exc}")
            return
        if not stop.is_set():
            log.critical("worker %s ended while the service runs", name)
            stop.fail(f"worker {name} ended")

    thread = threading.Thread(target=run, name=name, daemon=True)
    thread.start()
    return thread


def drain(
    channel: Any,
    stop: threading.Event,
    handle: Callable[[Received], None],
    rejections: Rejections | None = None,
    poll_s: float = 0.05,
) -> None:
    """Hand each sample of a subscriber's FIFO ``channel`` (or each query of a queryable's) to ``handle``,
    :func:`guarded`, until ``stop`` is set: the worker-thread side of a subscriber whose work must not run in the
    Zenoh callback."""
    take = guarded(handle, rejections)
    while not stop.is_set():
        sample = channel.try_recv()
        if sample is None:
            stop.wait(poll_s)
        else:
            take(sample)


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


Settings = TypeVar("Settings", bound=BaseSettings)


class MechanismSettings(BaseSettings):
    """A service's mechanism (``<PREFIX>_MECHANISM``): it serves that mechanism's keys ``obik/<mechanism>/...``;
    "" (unset) the default mechanism's (``obik/...``). Checked when read: a bad name stops the service."""

    mechanism: str = ""

    @field_validator("mechanism")
    @classmethod
    def _a_mechanism(cls, name: str) -> str:
        topics.mechanism_keys(name)  # InvalidName, a ValueError, names the problem
        return name

    @property
    def keys(self) -> topics.Keys:
        return topics.mechanism_keys(self.mechanism)


def read_settings(service: str, settings: type[Settings]) -> Settings | None:
    """``settings`` read from the environment, or None after saying on stderr which variables are wrong and why
    (the service then exits with status 2, before joining the bus)."""
    try:
        return settings()
    except ValidationError as exc:
        prefix = str(settings.model_config.get("env_prefix", ""))
        wrong = "; ".join(f"{prefix}{str(e['loc'][0]).upper() if e['loc'] else ''}: {e['msg']}" for e in exc.errors())
        print(f"{service}: invalid settings: {wrong}", file=sys.stderr)
        return None


def configure_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def run_service(name: str, bus: BusSettings, start: Start, keys: topics.Keys = topics.DEFAULT) -> int:
    """Run service ``name``: open the session, declare ``obik/service/<name>`` (``keys``' mechanism's), call
    ``start(session, stop)`` (which declares the service's subscribers and queryables and may return something to
    close), then wait for a signal or a worker's death (:class:`Stop`). Returns the process exit code: 1 when a worker died."""
    stop = Stop()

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
        token = declare_presence(session, name, keys)
        log.info("%s: up (%s %s)", name, bus.mode, ",".join(bus.connect or bus.listen))
        stop.wait()
        token.undeclare()
        if handle is not None:
            handle.close()
    if stop.failure is not None:
        log.critical("%s: failed: %s", name, stop.failure)
        return 1
    log.info("%s: stopped", name)
    return 0
