"""A learning run over a real local stack: sim -> tracker -> structure on a Python Zenoh router on 127.0.0.1;
the model reaches late joiners on ``obik/model`` and answers ``obik/model/latest``; a bad request fails with a
reason on the bus and does not replace the model."""

import json
import queue
import urllib.request

import numpy as np
import pytest
import zenoh
import zenoh.ext

from services import stack
from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.structure.model_codec import from_message
from services.structure.report_truth import against_truth
from services.structure.store import ModelStore
from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.messages import LearnRequest, ModelMessage, RunStatus
from shared.model_channel import fetch_latest
from shared.runs import RunFollower, request_run
from tests.conftest import free_port, keypoint_rows, post_json, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _json(url: str) -> dict:
    try:
        with urllib.request.urlopen(url, timeout=2) as r:
            return json.loads(r.read())
    except OSError:
        return {}


def _run(session, request: LearnRequest, deadline_s: float = 300.0) -> list[RunStatus]:
    with RunFollower(session) as follower:
        assert request_run(session, request) is None
        return list(follower.events(request.run_id, deadline_s))


def test_learning_run_over_the_bus(tmp_path):
    cfg = stack.StackConfig(run_dir=tmp_path / "stack", port=free_port(), timeout_s=30)
    api_port = free_port()
    env = {
        "SIM_WIDTH": "320",
        "SIM_HEIGHT": "240",
        "TRACKER_POINTS_PER_CAMERA": "300",
        "TRACKER_WORK_DIR": str(tmp_path / "runs"),
        "SIM_DATASET_ROOT": str(tmp_path / "datasets"),
        "STRUCTURE_MODEL_DIR": str(tmp_path / "model"),
        "API_PORT": str(api_port),
        "API_MODEL_DIR": str(tmp_path / "api-model"),
    }
    stack.up(cfg, env)
    try:
        with open_session(BusSettings(connect=[cfg.endpoint])) as session:
            events = _run(
                session, LearnRequest(run_id="run1", trajectory="single:shoulder_lift", frames=50, static_frames=12)
            )
            assert events[-1].service == "structure" and events[-1].state == "done", events
            model = fetch_latest(session)
            assert model is not None
            # the gateway picks the model up from the bus and persists it
            api = f"http://127.0.0.1:{api_port}"
            assert wait_for(lambda: _json(api + "/v1/model").get("version") == model.model["version"], 20)
            # an estimate at the reference configuration (the keypoints where the model saw them) is all zeros,
            # and the same estimate arrives on obik/joints
            joints: queue.Queue = queue.Queue()
            jsub = session.declare_subscriber(topics.JOINTS, lambda s: joints.put(json.loads(s.payload.to_bytes())))
            X = from_message(model).kinematics.X
            answer = post_json(api + "/v1/estimate/keypoints", {"points": keypoint_rows(X)})
            assert max(abs(v) for v in answer["position"] if v is not None) < 1e-3
            published = joints.get(timeout=10)
            assert published["position"] == answer["position"] and published["model_version"] == model.model["version"]
            jsub.undeclare()
            joints = model.model["joints"]
            assert len(model.model["bodies"]) >= 2 and joints and joints[0]["type"] == "revolute"
            # the true shoulder_lift axis at the home pose (pan 0.3 rad): horizontal, perpendicular to the pan direction
            axis = np.asarray(joints[0]["axis"])
            assert abs(axis[2]) < 0.05 and abs(abs(axis @ [-np.sin(0.3), np.cos(0.3), 0.0]) - 1) < 0.01
            # the simulator's joints rode beside the frames: the report scores the model against them
            store = ModelStore(tmp_path / "model")
            rows = against_truth(store.load().doc["joints"], store.figures(store.load()))
            lift = [r for r in rows if r.truth == "shoulder_lift"]
            assert len(lift) == 1 and lift[0].median < 0.5, rows
            assert (tmp_path / "model" / "report" / "joints_truth.png").is_file()

            # a late joiner gets the latest model from the advanced publisher's cache
            got: queue.Queue = queue.Queue()
            sub = zenoh.ext.declare_advanced_subscriber(
                session,
                topics.MODEL,
                lambda s: got.put(codec.decode(s.payload.to_bytes(), ModelMessage)),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
            )
            assert got.get(timeout=10).model["version"] == model.model["version"]
            sub.undeclare()

            # a bad request fails with a reason, and the model stays
            events = _run(session, LearnRequest(run_id="run2", trajectory="single:knee", frames=20))
            assert events[-1].state == "failed" and "knee" in events[-1].message
            assert fetch_latest(session).model["version"] == model.model["version"]

            # a run can be stopped; the simulator says so, and a second start while one runs is refused
            with RunFollower(session) as follower:
                assert request_run(session, LearnRequest(run_id="long", frames=2000, static_frames=0)) is None
                busy = request_run(session, LearnRequest(run_id="other"))
                assert busy is not None and "already in progress" in busy
                assert request_run(session, LearnRequest(run_id="long", action="stop")) is None
                ev = next(e for e in follower.events("long", 60) if e.service == "sim" and e.state != "running")
            assert ev.state == "failed" and "stopped" in ev.message
            assert fetch_latest(session).model["version"] == model.model["version"]  # a stopped run is not learned

            # a recorded dataset replays through the same pipeline (a user's real recording would)
            root = record(
                Simulation.prepare(SimConfig(trajectory="single:elbow", frames=45, width=320, height=240)),
                tmp_path / "datasets" / "rec",
            )
            # read only from under the simulator's dataset root: an absolute path elsewhere is refused
            refused = request_run(session, LearnRequest(run_id="run4", dataset=str(root), static_frames=0))
            assert refused is not None and "relative" in refused
            events = _run(session, LearnRequest(run_id="run3", dataset="rec", static_frames=0, force=True))
            assert events[-1].service == "structure" and events[-1].state == "done", events
            replayed = fetch_latest(session)
            assert replayed.model["version"] != model.model["version"]
            assert any(j["type"] == "revolute" for j in replayed.model["joints"])
            assert wait_for(lambda: _json(api + "/v1/model").get("version") == replayed.model["version"], 20)
    finally:
        stack.down(cfg)
    # restarted without a bus, the gateway still serves the persisted model
    from fastapi.testclient import TestClient

    from services.api.app import create_app
    from services.api.bus import load_persisted
    from services.api.gateway import ModelHolder
    from services.api.settings import ApiSettings

    holder = ModelHolder()
    load_persisted(ModelStore(tmp_path / "api-model"), holder)
    served = TestClient(create_app(ApiSettings(), holder)).get("/v1/model").json()
    assert served["state"] == "ready" and served["version"] == replayed.model["version"]
