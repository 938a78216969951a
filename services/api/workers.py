"""Estimate workers on the bus: processes (on this host or on another joined by a Zenoh router) that estimate the
gateway's uploaded image sets, sharing the load.

A worker (:class:`EstimateWorker`) holds, per mechanism, a queryable and a liveliness token on
``obik/estimate/<worker>`` (``obik/<mechanism>/estimate/<worker>``). The gateway's :class:`WorkerPool` of a
mechanism sees the workers come and go by their tokens and sends each image set to one of them
(:class:`~shared.messages.EstimateRequest`): a stream's image sets always to the same worker while it lives (the
highest of the stream's rendezvous hashes with the live workers), so that it follows the stream from where its
last image set left off; a cold start to the worker with the fewest image sets in flight (in turn among equals). An image set is
estimated once: it goes to another worker only when its worker left the bus without answering (a killed worker's
share is taken over by the others: each of its streams starts afresh on its new worker). A worker that answers
late is not asked again for that image set: the client gets 504. While no worker is on the bus (none started
yet, all gone, the router down) the gateway estimates the image sets itself, as without workers.
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Callable

import msgspec
import numpy as np
import zenoh

from services.api.estimates import Files, Refused, estimate_here
from services.api.gateway import ModelHolder, StreamsFull
from services.estimation.image_sets import Prepared
from shared import codec, topics
from shared.codec import CodecError
from shared.messages import EstimateRefusal, EstimateRequest, ImageFile, JointState
from shared.service import Rejections, Stop, drain, spawn

log = logging.getLogger(__name__)

GONE_S = 1.0  # after a query with no answer: how long to wait for its worker's token to vanish (it left the bus)
HERE = ""  # no worker: the gateway itself

Here = Callable[[Prepared, Files, "str | None", float, int, bool], JointState]  # estimate_here, its holder bound


def _rank(stream: str, worker: str) -> bytes:
    return hashlib.blake2b(f"{stream}\0{worker}".encode(), digest_size=8).digest()


def _zenoh_timeout(reply: zenoh.Reply) -> bool:
    """Whether ``reply`` is zenoh's own "Timeout" error, not a worker's: the querying session's (no replier) or,
    on a loaded machine, one that a router on the way sends with its own id (a worker's refusal is JSON; the
    payload is zenoh 1.x's wording, pinned in pyproject.toml)."""
    if reply.ok is not None:
        return False
    return reply.replier_id is None or (reply.err is not None and reply.err.payload.to_bytes() == b"Timeout")


class WorkerPool:
    """The estimate workers of ``keys``' mechanism, as the gateway sees them; :meth:`estimate` is
    :class:`~services.api.estimates.Estimates`'. ``timeout_s``: how long an image set may take a worker. While
    no worker is on the bus, image sets are estimated ``here`` (in the gateway, following its streams there)."""

    def __init__(
        self, session: zenoh.Session, keys: topics.Keys, timeout_s: float, stream_idle_s: float, here: Here
    ) -> None:
        self._session, self._keys, self._timeout_s, self._idle_s = session, keys, timeout_s, stream_idle_s
        self._here = here
        self._lock = threading.Condition()
        self._in_flight: dict[str, int] = {}  # by live worker
        self._last: dict[str, tuple[str, float]] = {}  # by stream: the worker of its last image set (HERE), when
        self._turn = 0  # cold starts so far: whose turn it is among the least busy
        self._alone = False  # whether the last image set was estimated here for want of a worker
        self._tokens = session.liveliness().declare_subscriber(keys.estimate_workers_all, self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        worker = self._keys.estimate_worker_id(str(sample.key_expr))
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._in_flight.pop(worker, None)
                log.info("estimate worker %s left", worker)
            elif worker not in self._in_flight:
                self._in_flight[worker] = 0
                log.info("estimate worker %s joined", worker)
            self._lock.notify_all()

    def _choose(self, stream: str | None, tried: set[str]) -> tuple[str, bool]:
        """A live worker not ``tried`` for an image set of ``stream`` (:data:`HERE` when there is none), and whether
        it had the stream's last image set. Counts the image set in flight there."""
        now = time.monotonic()
        with self._lock:
            live = [w for w in self._in_flight if w not in tried]
            if stream is None:
                if not live:
                    return HERE, False
                fewest = min(self._in_flight[w] for w in live)
                idle = sorted(w for w in live if self._in_flight[w] == fewest)
                self._turn += 1
                worker = idle[self._turn % len(idle)]  # the least busy, in turn among equals
                self._in_flight[worker] += 1
                return worker, False
            worker = max(live, key=lambda w: _rank(stream, w)) if live else HERE
            last = self._last.get(stream)
            continues = last is not None and last[0] == worker and now - last[1] <= self._idle_s
            self._last = {s: wt for s, wt in self._last.items() if now - wt[1] <= self._idle_s}
            self._last[stream] = (worker, now)
            if worker != HERE:
                self._in_flight[worker] += 1
            return worker, continues

    def _done(self, worker: str) -> None:
        with self._lock:
            if worker in self._in_flight:
                self._in_flight[worker] -= 1

    def _left(self, worker: str) -> bool:
        """Whether ``worker`` left the bus (its token vanishes within :data:`GONE_S` if it did)."""
        with self._lock:
            return self._lock.wait_for(lambda: worker not in self._in_flight, GONE_S)

    def estimate(
        self, served: Prepared, files: Files, stream: str | None, started: float, arrival: int
    ) -> tuple[JointState, str | None]:
        uploads = [ImageFile(f, kind, np.frombuffer(data, np.uint8)) for f, (data, kind) in files.items()]
        tried: set[str] = set()
        while (chosen := self._choose(stream, tried))[0] != HERE:
            worker, continues = chosen
            if self._alone:
                self._alone = False
                log.info("estimate workers are back: image sets go to them again")
            request = EstimateRequest(served.model.version, stream, continues, uploads)
            try:
                replies = [  # not zenoh's own "Timeout": the worker did not answer in time
                    r
                    for r in self._session.get(
                        self._keys.estimate_worker(worker), payload=codec.encode(request), timeout=self._timeout_s
                    )
                    if not _zenoh_timeout(r)
                ]
            finally:
                self._done(worker)
            if replies:
                return self._answer(replies[0], worker, started), worker
            if not self._left(worker):
                raise Refused(504, f"estimate worker {worker} did not answer within {self._timeout_s:g} s", 1)
            log.warning("estimate worker %s left before answering; the image set goes to another", worker)
            tried.add(worker)
        if not self._alone:
            self._alone = True
            log.warning("no estimate worker is on the bus: image sets are estimated in the gateway meanwhile")
        return self._here(served, files, stream, started, arrival, chosen[1]), None

    def _answer(self, reply: zenoh.Reply, worker: str, started: float) -> JointState:
        try:
            if reply.ok is not None:
                state = codec.decode(reply.ok.payload.to_bytes(), JointState)
                return msgspec.structs.replace(state, latency_ms=(time.perf_counter() - started) * 1000)
            err = reply.err.payload.to_bytes() if reply.err is not None else b""
            refusal = codec.decode(err, EstimateRefusal)
        except CodecError as exc:
            raise Refused(502, f"estimate worker {worker} answered what is not an estimate: {exc}") from exc
        raise Refused(refusal.status, refusal.message, 1 if refusal.status >= 500 else None)

    def close(self) -> None:
        self._tokens.undeclare()


class EstimateWorker:
    """Estimates the image sets asked of worker ``worker_id`` on ``keys``' mechanism with ``holder``'s model, in
    ``threads`` threads, each stream followed in ``holder``. An image set for another model version than the one
    served waits up to ``wait_model_s`` for it (a new model reaches the gateway and the workers about together)."""

    def __init__(
        self,
        session: zenoh.Session,
        worker_id: str,
        holder: ModelHolder,
        max_file_bytes: int,
        stop: Stop,
        rejections: Rejections,
        keys: topics.Keys = topics.DEFAULT,
        threads: int = 2,
        wait_model_s: float = 5.0,
    ) -> None:
        self.worker_id, self.holder = worker_id, holder
        self._max_file_bytes, self._wait_model_s = max_file_bytes, wait_model_s
        self._key = keys.estimate_worker(worker_id)
        self._queries = session.declare_queryable(self._key, zenoh.handlers.FifoChannel(64))
        self._threads = [
            spawn(f"estimate-{keys.root}-{i}", lambda: drain(self._queries, stop, self._on_query, rejections), stop)
            for i in range(threads)
        ]
        self._token = session.liveliness().declare_token(self._key)  # last: the pools see it once it answers

    def _on_query(self, query: zenoh.Query) -> None:
        started = time.perf_counter()
        try:
            state = self.answer(
                codec.decode(query.payload.to_bytes() if query.payload else b"", EstimateRequest), started
            )
        except CodecError as exc:
            query.reply_err(codec.encode(EstimateRefusal(400, f"not an estimate request: {exc}")))
        except Refused as exc:
            query.reply_err(codec.encode(EstimateRefusal(exc.status, exc.message)))
        else:
            query.reply(self._key, codec.encode(state))
        finally:
            query.drop()

    def answer(self, request: EstimateRequest, started: float) -> JointState:
        """The joint values of ``request``'s image set; raises :class:`~services.api.estimates.Refused`."""
        arrival = self.holder.arrival()
        served = self.holder.served()
        if served is None or served.model.version != request.model_version:
            if not self.holder.wait_serving(request.model_version, self._wait_model_s):
                now = "no model" if served is None else f"model {served.model.version}"
                raise Refused(503, f"estimate worker {self.worker_id} serves {now}, not {request.model_version}")
            served = self.holder.served()
            assert served is not None
        if request.stream is not None:
            try:
                self.holder.admit(request.stream)
            except StreamsFull as exc:
                raise Refused(429, str(exc)) from exc
        files = {f.field: (f.data.tobytes(), f.content_type) for f in request.files}
        return estimate_here(
            self.holder, served, files, self._max_file_bytes, request.stream, started, arrival, request.continues
        )

    def close(self) -> None:
        self._token.undeclare()
        for thread in self._threads:
            thread.join(timeout=10)
        self._queries.undeclare()
