"""Hostile and broken bus messages (issue 26, items 1-3): no message writes or deletes a file outside its
service's folders, one bad message never stops a worker, and a bad model is never persisted. Real Zenoh
sessions over a router on 127.0.0.1; the services run in-process."""

import threading
import time

import msgspec
import numpy as np
import pytest

from services.api.bus import GatewayBus
from services.api.gateway import ModelHolder
from services.sim.service import SimService
from services.sim.settings import SimSettings
from services.structure.model_codec import encode_sidecar, model_message
from services.structure.service import StructureService
from services.structure.settings import StructureSettings
from services.structure.store import ModelStore
from services.tracker.service import TrackerService
from services.tracker.settings import TrackerSettings
from shared import codec, topics
from shared.bus import BusSettings, alive_services, open_session
from shared.messages import CameraInfo, FrameSet, LearnRequest, ModelMessage, TrackSet
from shared.runs import RunBook, request_run
from shared.service import Stop, run_service, spawn
from tests.conftest import free_port, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as session:
        yield endpoint, session


def client(endpoint):
    return open_session(BusSettings(connect=[endpoint]))


def raw(msg: msgspec.Struct) -> bytes:
    """``msg`` encoded without validation, as a buggy or hostile client would send it."""
    return codec.encode(msg)


def camera(cid="cam0", w=8, h=6) -> CameraInfo:
    return CameraInfo(cid, w, h, [5.0, 0, 4, 0, 5, 3, 0, 0, 1], [], np.eye(4).ravel().tolist())


def frame_set(run_id: str, cid="cam0", seq=0, last=False) -> FrameSet:
    rgb, depth = np.zeros((1, 6, 8, 3), np.uint8), np.full((1, 6, 8), 1000, np.uint16)
    return FrameSet(run_id, seq, 3, 0.0, "static", last, [camera(cid)], rgb, depth)


@pytest.mark.parametrize(
    ("run_id", "cid"), [("../model", "cam0"), ("run", "../../model"), ("/abs", "cam0"), ("..", "c")]
)
def test_a_traversing_frame_set_touches_nothing_outside_the_work_dir(router, tmp_path, run_id, cid):
    endpoint, session = router
    model_dir = tmp_path / "model"
    model_dir.mkdir()
    (model_dir / "model.json").write_text("{}")
    work = tmp_path / "work"
    stop = Stop()
    tracker = TrackerService(session, TrackerSettings(work_dir=work, idle_timeout_s=60), stop)
    try:
        with client(endpoint) as c:
            pub = c.declare_publisher(topics.SIM_FRAMES)
            time.sleep(0.3)
            pub.put(raw(frame_set(run_id, cid)))
            assert wait_for(lambda: sum(tracker.rejections.counts().values()) == 1, 10)
            pub.put(raw(frame_set("good")))  # the worker lives on and takes the next run
            assert wait_for(lambda: (work / "good" / "cam0" / "rgb").is_dir(), 10)
        assert (model_dir / "model.json").read_text() == "{}" and sorted(p.name for p in work.iterdir()) == ["good"]
        assert not stop.is_set()
    finally:
        stop.set()
        tracker.close()


def test_a_model_message_with_a_traversing_name_writes_nothing_outside_the_store(router, tmp_path, two_joint_model):
    endpoint, session = router
    _, model = two_joint_model
    message = model_message(model)
    hostile = ModelMessage(
        dict(message.model, sidecar="../../x.npz", reference="../../ref"), message.sidecar, {"../../y": b"z"}
    )
    good = ModelMessage(dict(message.model, sidecar="../../x.npz"), message.sidecar)
    holder, stop = ModelHolder(), Stop()
    bus = GatewayBus(session, holder, ModelStore(tmp_path / "store" / "api"), stop, RunBook({}))
    try:
        with client(endpoint) as c:
            pub = c.declare_publisher(topics.MODEL)
            time.sleep(0.5)
            pub.put(raw(hostile))  # the reference name does not match the pattern: refused by the codec
            assert wait_for(lambda: bus.rejected().get(topics.MODEL) == 1, 10)
            pub.put(raw(good))  # the store names its files itself; the message's sidecar name is ignored
            assert wait_for(lambda: holder.get() is not None, 10)
        files = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
        assert all(f.startswith("store/api/") for f in files), files
        assert not (tmp_path / "x.npz").exists() and not stop.is_set()
    finally:
        bus.close()


def _sidecar_of_other_lengths(model) -> bytes:
    import io

    buf = io.BytesIO()
    k = model.kinematics
    np.savez(buf, X=k.X, body=k.body[:-5], descriptors=model.descriptors, camera=model.camera, uv=model.uv)
    return buf.getvalue()


def test_bad_models_are_never_persisted_and_never_stop_the_gateway(router, tmp_path, one_joint_model, two_joint_model):
    endpoint, session = router
    _, first = one_joint_model
    _, second = two_joint_model
    store = ModelStore(tmp_path / "api")
    first = store.save(first)
    before = {p.name: p.read_bytes() for p in store.root.iterdir() if p.is_file()}
    holder, stop = ModelHolder(first), Stop()
    bus = GatewayBus(session, holder, store, stop, RunBook({}))
    bad = [
        ModelMessage(dict(second.doc, version="v-empty"), b""),  # an empty sidecar (EOFError killed the thread)
        ModelMessage(dict(second.doc, version="v-lengths"), _sidecar_of_other_lengths(second)),
        ModelMessage(
            dict(second.doc, version="v-joint", joints=[dict(second.doc["joints"][0], parent=7)]),
            encode_sidecar(second),
        ),
        ModelMessage(
            dict(second.doc, version="v-axis", joints=[dict(j, axis=[0, 0, 2]) for j in second.doc["joints"]]),
            encode_sidecar(second),
        ),
    ]
    try:
        with client(endpoint) as c:
            pub = c.declare_publisher(topics.MODEL)
            time.sleep(0.5)
            for m in bad:
                pub.put(raw(m))
            pub.put(b"\x00garbage")
            assert wait_for(lambda: bus.rejected().get(topics.MODEL) == len(bad) + 1, 10), bus.rejected()
            assert {p.name: p.read_bytes() for p in store.root.iterdir() if p.is_file()} == before
            assert holder.get().version == first.version
            pub.put(raw(model_message(second)))  # the worker lives: the next good model is taken
            assert wait_for(lambda: holder.get().version == second.version, 10)
        assert store.load().version == second.version and not stop.is_set()
    finally:
        bus.close()


def _track_set(t) -> TrackSet:
    """The track set of tracks ``t`` (no cameras, no reference images)."""
    return TrackSet(
        "run",
        0,
        [],
        t.points,
        t.visible,
        t.camera.astype(np.int16),
        t.descriptors,
        t.uv,
        np.zeros((0, 1, 1, 3), np.uint8),
        np.zeros((0, 1, 1), np.uint16),
    )


def test_a_broken_track_set_is_skipped_and_the_next_one_learned(router, tmp_path, two_joint_model):
    endpoint, session = router
    m, _ = two_joint_model
    good = _track_set(m.tracks)
    payload = codec.encode(good)
    broken = payload.replace(b'"offset"', b'"offzet"', 1)  # an array without its offset (a KeyError before)
    stop = Stop()
    service = StructureService(session, StructureSettings(model_dir=tmp_path / "model"), stop)
    try:
        with client(endpoint) as c:
            pub = c.declare_publisher(topics.TRACKS)
            time.sleep(0.3)
            pub.put(broken)
            assert wait_for(lambda: service.rejections.counts().get(topics.TRACKS) == 1, 10)
            pub.put(payload)
            assert wait_for(lambda: service.current is not None, 60)
        assert len(service.current.doc["joints"]) == 2 and not stop.is_set()
    finally:
        stop.set()
        service.close()


class _Said(list):
    """A run status reporter that keeps what it is told, then tells it on."""

    def __init__(self, reporter) -> None:
        super().__init__()
        self.reporter = reporter

    def __call__(self, run, state, who, message=""):
        self.append((run, state, message))
        self.reporter(run, state, who, message)

    def close(self) -> None:
        self.reporter.close()


def test_depth_check_images_that_fit_no_camera_fail_the_run_by_name_and_keep_the_model(
    router, tmp_path, two_joint_model
):
    _, session = router
    good = _track_set(two_joint_model[0].tracks)
    stop = Stop()
    service = StructureService(session, StructureSettings(model_dir=tmp_path / "model"), stop)
    said = _Said(service.status)
    service.status = said  # type: ignore[assignment]
    try:
        first = service.learn(good)
        bad = msgspec.structs.replace(
            good, run_id="bad", check_frames=[1], check_depth_mm=np.zeros((1, 1, 2, 2), np.uint16)
        )
        assert first is not None and service.learn(bad) is None
        assert service.current.version == first.version and service.store.load().version == first.version
        assert said[-1][:2] == ("bad", "failed") and "depth check images" in said[-1][2], said[-1]
    finally:
        stop.set()
        service.close()


@pytest.mark.parametrize("dataset", ["/etc", "../outside", "a/../../b", ""])
def test_the_sim_reads_datasets_only_from_its_root(router, tmp_path, dataset):
    endpoint, session = router
    sim = SimService(session, SimSettings(dataset_root=tmp_path / "datasets"))
    try:
        with client(endpoint) as c:
            why = request_run(c, LearnRequest("r", dataset=dataset))
        assert why is not None and ("dataset" in why or "path part" in why), why
    finally:
        sim.close()


def test_a_worker_that_dies_takes_the_service_off_the_bus(router):
    endpoint, _ = router
    result = {}

    def start(session, stop):
        def work():
            stop.wait(0.5)
            raise RuntimeError("boom")

        spawn("doomed", work, stop)

    bus = BusSettings(connect=[endpoint])
    thread = threading.Thread(target=lambda: result.update(code=run_service("doomed", bus, start)), daemon=True)
    # run_service installs signal handlers, which only the main thread may do: run it there instead
    import signal

    original = signal.signal
    signal.signal = lambda *a: None  # the handlers are not what this test is about
    try:
        thread.start()
        with client(endpoint) as c:
            assert wait_for(lambda: "doomed" in alive_services(c, 0.5), 10)
            thread.join(15)
            assert result.get("code") == 1
            assert wait_for(lambda: "doomed" not in alive_services(c, 0.5), 10)
    finally:
        signal.signal = original
