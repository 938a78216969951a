"""Estimate workers on the bus (issue 23, part 5), in-process over a router on 127.0.0.1: what a worker refuses and
how it says so, and how the gateway's pool picks workers (a stream stays on its worker and is followed there, a
cold start goes to the least busy, a worker gone hands its streams on afresh, a silent worker is a 504, none at
all means estimating in the gateway)."""

import time
from concurrent.futures import ThreadPoolExecutor

import msgspec
import numpy as np
import pytest
import zenoh

from services.api.estimates import Refused
from services.api.gateway import ModelHolder
from services.api.workers import EstimateWorker, WorkerPool
from services.estimation.image_sets import Prepared
from services.structure.learn import learn
from services.structure.model import build_model
from shared import codec, topics
from shared.messages import EstimateRefusal, EstimateRequest, ImageFile, JointState
from shared.rig import Camera
from shared.service import Rejections, Stop
from tests.conftest import wait_for
from tests.faults.test_bus import client, router  # noqa: F401 - the fixture

pytestmark = pytest.mark.integration

KEYS = topics.DEFAULT


def _state(version: str = "v1") -> JointState:
    return JointState(version, ["joint_1"], [0.25], ["revolute"], 0.5, 1.0)


def _ask(session, worker: str, payload: bytes) -> EstimateRefusal:
    (reply,) = list(session.get(KEYS.estimate_worker(worker), payload=payload, timeout=10))
    assert reply.err is not None, reply.ok
    return codec.decode(reply.err.payload.to_bytes(), EstimateRefusal)


def test_a_worker_refuses_what_it_cannot_estimate_naming_the_problem(router, one_joint_model):  # noqa: F811
    endpoint, session = router
    m, _ = one_joint_model
    cam = Camera.create("cam0", 8, 6, [[5, 0, 4], [0, 5, 3], [0, 0, 1]], np.eye(4))
    model = build_model(learn(m.tracks), m.tracks, [cam])  # a camera, no reference images of it
    stop = Stop()
    with client(endpoint) as worker_session:
        worker = EstimateWorker(worker_session, "w1", ModelHolder(model), 100, stop, Rejections(), wait_model_s=0.2)
        try:
            png = ImageFile("rgb_cam0", "image/png", np.zeros(10, np.uint8))

            def request(version: str = model.version, files=(png,)) -> bytes:
                return codec.encode(EstimateRequest(version, "s", True, list(files)))

            # its token is declared after its queryable: once the router has the one, it routes to the other
            assert wait_for(lambda: any(r.ok for r in session.liveliness().get(KEYS.estimate_worker("w1"))))
            assert _ask(session, "w1", b"garbage").status == 400
            refusal = _ask(session, "w1", request(version="v0"))
            assert refusal.status == 503 and f"serves model {model.version}, not v0" in refusal.message
            refusal = _ask(session, "w1", request(files=(msgspec.structs.replace(png, field="rgb_cam9"),)))
            assert refusal.status == 422 and "unknown camera 'cam9'" in refusal.message, refusal
            refusal = _ask(session, "w1", request())
            assert refusal.status == 422 and "depth_cam0" in refusal.message, refusal
            depth = ImageFile("depth_cam0", "image/png", np.zeros(10, np.uint8))
            big = ImageFile("rgb_cam0", "image/png", np.zeros(200, np.uint8))
            assert _ask(session, "w1", request(files=(big, depth))).status == 413
            text = ImageFile("rgb_cam0", "text/plain", np.zeros(10, np.uint8))
            assert _ask(session, "w1", request(files=(text, depth))).status == 415
        finally:
            stop.set()
            worker.close()


class FakeWorker:
    """A worker on the bus that answers every image set with the same joint values and notes what it was asked
    (stream, continues); ``silent``: drops every query unanswered; ``slow``: answers it that many seconds late."""

    def __init__(self, session: zenoh.Session, worker_id: str, silent: bool = False) -> None:
        self.asked: list[tuple[str | None, bool]] = []
        self.silent, self.slow = silent, 0.0
        key = KEYS.estimate_worker(worker_id)
        self._queryable = session.declare_queryable(key, self._on_query)
        self._token = session.liveliness().declare_token(key)
        self._key = key

    def _on_query(self, query: zenoh.Query) -> None:
        request = codec.decode(query.payload.to_bytes(), EstimateRequest)
        self.asked.append((request.stream, request.continues))
        time.sleep(self.slow)
        if not self.silent:
            query.reply(self._key, codec.encode(_state(request.model_version)))

    def leave(self) -> None:
        self._token.undeclare()
        self._queryable.undeclare()


def test_the_pool_keeps_a_stream_on_its_worker_and_hands_it_on_afresh(router, one_joint_model):  # noqa: F811
    endpoint, _ = router
    _, model = one_joint_model
    here: list[tuple[str | None, bool]] = []

    def estimate_here(served, files, stream, started, arrival, continues) -> JointState:
        here.append((stream, continues))
        return _state("here")

    with client(endpoint) as workers_session, client(endpoint) as api_session:
        served = Prepared.create(model, ThreadPoolExecutor(1))
        pool = WorkerPool(api_session, KEYS, 2.0, 300.0, estimate_here)
        files = {"rgb_cam0": (b"png", "image/png")}

        def ask(stream: str | None) -> str | None:
            return pool.estimate(served, files, stream, 0.0, 0)[1]

        try:
            assert ask("s") is None and here == [("s", False)]  # no worker yet: estimated in the gateway
            assert ask("s") is None and here[-1] == ("s", True)  # and followed there
            a, b = FakeWorker(workers_session, "a"), FakeWorker(workers_session, "b")
            assert wait_for(lambda: {ask(None), ask(None)} == {"a", "b"})  # cold starts: the least busy
            chosen = {ask("s") for _ in range(4)}
            assert len(chosen) == 1, chosen  # one stream, one worker
            mine, other = (a, b) if chosen == {"a"} else (b, a)
            assert [c for s, c in mine.asked if s == "s"] == [False, True, True, True]  # followed there
            streams = {s: ask(s) for s in (f"t{n}" for n in range(12))}
            assert set(streams.values()) == {"a", "b"}, streams  # the streams share the workers
            mine.leave()  # gone, its queryable with it: the image set goes to the other, its stream afresh
            assert ask("s") != next(iter(chosen))
            assert [c for s, c in other.asked if s == "s"] == [False]
            other.silent = True
            with pytest.raises(Refused) as refused:
                ask("s")
            assert refused.value.status == 504 and "did not answer" in refused.value.message
            other.silent, other.slow = False, 3.0  # holds the query past the pool's 2 s: zenoh's own timeout
            with pytest.raises(Refused) as refused:
                ask("s")
            assert refused.value.status == 504 and "did not answer" in refused.value.message, refused.value.message
        finally:
            pool.close()


def test_a_workers_refusal_is_the_gateways_answer(router, one_joint_model):  # noqa: F811
    endpoint, session = router
    _, model = one_joint_model
    key = KEYS.estimate_worker("w")
    refuse = codec.encode(EstimateRefusal(415, "rgb_cam0: not an image type"))
    queryable = session.declare_queryable(key, lambda q: q.reply_err(refuse))
    token = session.liveliness().declare_token(key)
    with client(endpoint) as api_session:
        pool = WorkerPool(api_session, KEYS, 2.0, 300.0, lambda *_: _state("here"))
        served = Prepared.create(model, ThreadPoolExecutor(1))

        def refusal() -> tuple[int, str] | None:
            try:
                pool.estimate(served, {"rgb_cam0": (b"png", "text/plain")}, None, 0.0, 0)
            except Refused as exc:
                return exc.status, exc.message
            return None  # estimated here: the pool has not seen the worker yet

        try:
            assert wait_for(lambda: refusal() is not None)
            assert refusal() == (415, "rgb_cam0: not an image type")
        finally:
            pool.close()
            token.undeclare()
            queryable.undeclare()
