"""Gateway routes through TestClient: keypoint estimates against a synthetic mechanism, and bad requests."""

import json
import math

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.api.app import create_app
from services.api.gateway import ModelHolder, StreamsFull
from services.api.settings import ApiSettings
from services.structure.learn import learn
from services.structure.model import build_model
from shared.tracks import Tracks3D
from tests.conftest import keypoint_rows
from tests.unit.structure.synthetic import Joint, chain


@pytest.fixture(scope="module")
def mechanism():
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)])
    learned = learn(m.tracks)
    return m, learned, build_model(learned, m.tracks, [])


def client(model=None, **settings):
    return TestClient(create_app(ApiSettings(**settings), ModelHolder(model)))


def _points(m, k):
    return keypoint_rows(m.tracks.points[k])


def test_health_and_readiness():
    c = client()
    assert c.get("/healthz").status_code == 200
    r = c.get("/readyz")
    assert r.status_code == 503 and r.headers["retry-after"] == "5"
    assert c.get("/v1/model").json() == {"state": "none", "version": None}


def test_keypoints_give_the_joint_values(mechanism):
    m, learned, model = mechanism
    c = client(model)
    assert c.get("/readyz").status_code == 200
    info = c.get("/v1/model").json()
    assert info["state"] == "ready" and info["version"] == model.version and len(info["joints"]) == 2
    k = 41
    r = c.post("/v1/estimate/keypoints", json={"points": _points(m, k)})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["name"] == ["joint_1", "joint_2"] and body["type"] == ["revolute", "revolute"]
    for i in range(2):
        sign = 1.0 if np.nansum(learned.joint_values[:, i] * m.values[:, i]) >= 0 else -1.0
        assert abs(sign * body["position"][i] - m.values[k, i]) < math.radians(0.3)
    assert body["residual_mm"] < 3 and body["latency_ms"] > 0 and body["bodies_missing"] == []
    assert body["bodies_found"] == {str(b["id"]): True for b in model.doc["bodies"]}


def test_unseen_bodies_are_reported_and_their_joints_null(mechanism):
    m, _, model = mechanism
    pts = _points(m, 10)
    last = model.doc["chain"][-1]
    pts = [None if model.kinematics.body[i] == last else p for i, p in enumerate(pts)]
    body = client(model).post("/v1/estimate/keypoints", json={"points": pts}).json()
    assert last in body["bodies_missing"] and body["position"][1] is None and body["position"][0] is not None
    assert (
        body["bodies_found"][str(last)] is False and sum(body["bodies_found"].values()) == len(model.doc["bodies"]) - 1
    )


BAD = [
    ("wrong count", {"json": {"points": [[0, 0, 0]]}}, 422, "expected"),
    ("not a triple", {"json": {"points": "WRONG_LEN"}}, 422, "expected [x, y, z]"),
    ("NaN", {"json": {"points": "NAN"}}, 422, "finite"),
    ("bad JSON", {"content": b"{not json", "headers": {"content-type": "application/json"}}, 422, ""),
    ("missing field", {"json": {"pts": []}}, 422, "points"),
    (
        "wrong content type",
        {"content": b"x=1", "headers": {"content-type": "application/x-www-form-urlencoded"}},
        415,
        "application/json",
    ),
    ("empty body", {"content": b"", "headers": {"content-type": "text/plain"}}, 415, "application/json"),
    ("oversize", {"content": b"0" * 2048, "headers": {"content-type": "application/json"}}, 413, "over 1024 bytes"),
]


@pytest.mark.parametrize(("name", "kwargs", "status", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_requests_get_a_4xx_naming_the_problem(mechanism, name, kwargs, status, message):
    m, _, model = mechanism
    pts = _points(m, 5)
    if kwargs.get("json", {}).get("points") == "WRONG_LEN":
        kwargs = {"json": {"points": [[0.0, 0.0]] + pts[1:]}}
    if kwargs.get("json", {}).get("points") == "NAN":
        kwargs = {
            "content": json.dumps({"points": [[float("nan"), 0.0, 0.0]] + pts[1:]}).encode(),
            "headers": {"content-type": "application/json"},
        }
    r = client(model, max_body_bytes=1024 if name == "oversize" else 32 << 20).post("/v1/estimate/keypoints", **kwargs)
    assert r.status_code == status, r.text
    assert message in json.dumps(r.json()["detail"])


def test_no_model_is_503_with_retry_after(mechanism):
    m, _, _ = mechanism
    r = client().post("/v1/estimate/keypoints", json={"points": _points(m, 0)})
    assert r.status_code == 503 and r.headers["retry-after"] == "5" and "no model" in r.json()["detail"]


@pytest.mark.parametrize("header", [None, "Bearer wrong", "secret"])
def test_api_key_guards_v1_but_not_health(mechanism, header):
    _, _, model = mechanism
    c = client(model, api_key="secret")
    headers = {} if header is None else {"Authorization": header}
    assert c.get("/v1/model", headers=headers).status_code == 401
    assert c.post("/v1/estimate/keypoints", json={"points": []}, headers=headers).status_code == 401
    assert c.get("/healthz").status_code == 200 and c.get("/readyz").status_code == 200
    assert c.get("/v1/model", headers={"Authorization": "Bearer secret"}).status_code == 200


def test_openapi_is_served():
    assert "/v1/estimate/keypoints" in client().get("/openapi.json").json()["paths"]


class FakeBus:
    """A hand-written stand-in for the gateway's bus side."""

    def __init__(self, refuse: str | None = None) -> None:
        self.published = []
        self.started = []
        self.refuse = refuse
        self.running = None

    def publish(self, state):
        self.published.append(state)

    def learning(self):
        return self.running

    def last_failure(self):
        return None

    def rejected(self):
        return {"obik/model": 2}

    def start_run(self, request):
        if self.refuse:
            return self.refuse
        self.started.append(request)
        from shared.messages import RunStatus

        self.running = RunStatus(
            run_id=request.run_id, service="sim", state="running", stage="sim", message="rendering"
        )
        return None


def test_learn_starts_a_run_and_the_model_says_learning(mechanism):
    _, _, model = mechanism
    bus = FakeBus()
    c = TestClient(create_app(ApiSettings(), ModelHolder(model), bus))
    r = c.post("/v1/learn", json={"trajectory": "sequential", "frames": 80})
    assert r.status_code == 202
    run_id = r.json()["run_id"]
    assert bus.started[0].run_id == run_id and bus.started[0].frames == 80 and bus.started[0].static_frames == 40
    info = c.get("/v1/model").json()
    assert info["state"] == "learning" and info["run"]["run_id"] == run_id and info["version"] == model.version
    assert c.post("/v1/learn", json={}).status_code == 409
    assert c.post("/v1/learn", json={"frames": 0}).status_code == 422


def test_learn_needs_a_bus_and_a_willing_simulator(mechanism):
    _, _, model = mechanism
    assert client(model).post("/v1/learn", json={}).status_code == 503
    c = TestClient(create_app(ApiSettings(), ModelHolder(model), FakeBus(refuse="no simulator on the bus")))
    r = c.post("/v1/learn", json={})
    assert r.status_code == 503 and "no simulator" in r.json()["detail"]


def test_estimates_are_published_and_counted(mechanism):
    m, _, model = mechanism
    bus = FakeBus()
    c = TestClient(create_app(ApiSettings(), ModelHolder(model), bus))
    assert c.post("/v1/estimate/keypoints", json={"points": _points(m, 3)}).status_code == 200
    assert len(bus.published) == 1 and bus.published[0].model_version == model.version
    text = c.get("/metrics").text
    assert 'obik_requests_total{route="/v1/estimate/keypoints",status="200"} 1.0' in text
    assert f'obik_model_info{{version="{model.version}"}} 1.0' in text
    assert "obik_estimate_seconds_count 1.0" in text


def test_the_newest_image_set_is_where_the_next_estimate_starts(mechanism):
    """With estimates in flight at once, one that arrived earlier but finishes later does not replace the start
    that a later arrival left; joints an image set could not see keep their last value."""
    _, _, model = mechanism
    holder = ModelHolder(model)
    early, late = holder.arrival(), holder.arrival()
    holder.remember(model.version, np.array([0.2, 0.3]), {}, late, "arm")
    holder.remember(model.version, np.array([0.1, 0.1]), {}, early, "arm")
    np.testing.assert_allclose(holder.last(model.version, "arm").positions, [0.2, 0.3])
    holder.remember(model.version, np.array([0.4, np.nan]), {}, holder.arrival(), "arm")
    np.testing.assert_allclose(holder.last(model.version, "arm").positions, [0.4, 0.3])


def test_streams_are_followed_apart_and_bounded(mechanism):
    """Each stream keeps its own start; a bad stream name is a 422, a new stream beyond the bound a 429 until one
    has been idle long enough to be forgotten."""
    _, _, model = mechanism
    holder = ModelHolder(model, max_streams=2, stream_idle_s=10)
    holder.admit("a", now=0.0)
    holder.admit("b", now=1.0)
    holder.remember(model.version, np.array([0.2, 0.3]), {}, holder.arrival(), "a")
    holder.remember(model.version, np.array([-0.1, 0.5]), {}, holder.arrival(), "b")
    np.testing.assert_allclose(holder.last(model.version, "a").positions, [0.2, 0.3])
    np.testing.assert_allclose(holder.last(model.version, "b").positions, [-0.1, 0.5])
    with pytest.raises(StreamsFull, match="2 streams are live"):
        holder.admit("c", now=5.0)
    holder.admit("b", now=9.0)
    holder.admit("c", now=10.5)  # "a" was idle for over 10 s: forgotten, with its start
    assert holder.last(model.version, "a") is None
    np.testing.assert_allclose(holder.last(model.version, "b").positions, [-0.1, 0.5])

    c = TestClient(create_app(ApiSettings(), ModelHolder(model, max_streams=1)))
    r = c.post("/v1/estimate", headers={"X-Obik-Stream": "../x"}, files={"rgb_cam0": ("a.png", b"", "image/png")})
    assert r.status_code == 422 and "invalid stream" in r.json()["detail"]
    r = c.post("/v1/estimate", headers={"X-Obik-Stream": "arm-1"}, files={"x": ("a.png", b"", "image/png")})
    assert r.status_code == 422  # admitted; the images are what is wrong
    r = c.post("/v1/estimate", headers={"X-Obik-Stream": "arm-2"}, files={"x": ("a.png", b"", "image/png")})
    assert r.status_code == 429 and "streams are live" in r.json()["detail"] and "Retry-After" in r.headers


def test_a_chunked_body_over_the_limit_is_refused(mechanism):
    """Without a Content-Length (a chunked upload) the body is counted as it streams in."""
    _, _, model = mechanism

    def chunks():
        for _ in range(20):
            yield b" " * 100

    r = client(model, max_body_bytes=1000).post(
        "/v1/estimate/keypoints", content=chunks(), headers={"content-type": "application/json"}
    )
    assert r.status_code == 413 and "over 1000 bytes" in r.json()["detail"]
    metrics = client(model).get("/metrics").text
    assert "obik_requests_total" in metrics


def test_an_image_set_without_a_stream_is_a_cold_start(mechanism, monkeypatch):
    """Without X-Obik-Stream an image set is estimated from itself alone: it starts from no stream's state, is
    not counted against the streams' bound, and leaves nothing behind for anyone to continue."""
    from services.api import estimates
    from shared.messages import JointState

    _, _, model = mechanism
    starts = []

    def estimate(prepared, files, max_file_bytes, last, started):
        starts.append(last)
        state = JointState(model.version, ["joint_1", "joint_2"], [0.1, 0.2], ["revolute"] * 2, 0.5, 1.0)
        return state, {}

    monkeypatch.setattr(estimates, "estimate_images", estimate)
    holder = ModelHolder(model, max_streams=1)
    c = TestClient(create_app(ApiSettings(), holder))
    files = {"rgb_cam0": ("a.png", b"png", "image/png")}
    assert c.post("/v1/estimate", files=files, headers={"X-Obik-Stream": "arm"}).status_code == 200
    assert c.post("/v1/estimate", files=files, headers={"X-Obik-Stream": "arm"}).status_code == 200
    assert starts[0] is None and starts[1] is not None  # the stream continues from its last image set
    np.testing.assert_allclose(starts[1].positions, [0.1, 0.2])
    r = c.post("/v1/estimate", files=files)  # the one stream allowed is live: a cold start is still answered
    assert r.status_code == 200 and starts[2] is None
    assert c.post("/v1/estimate", files=files).status_code == 200 and starts[3] is None  # nor continues the last
    np.testing.assert_allclose(holder.last(model.version, "arm").positions, [0.1, 0.2])
    assert c.post("/v1/estimate", files=files, headers={"X-Obik-Stream": "other"}).status_code == 429
    r = c.post("/v1/estimate", files=files, headers={"X-Obik-Stream": "s" * 65})
    assert r.status_code == 422 and "invalid stream" in r.json()["detail"]
    r = c.post("/v1/estimate", files=files, headers={"X-Obik-Stream": "sim-live"})
    assert r.status_code == 422 and "live simulator" in r.json()["detail"]  # the live follower's own stream
    header = c.get("/openapi.json").json()["paths"]["/v1/estimate"]["post"]["parameters"][0]
    assert header["name"] == "x-obik-stream" and "cold start" in header["description"]


def test_a_model_whose_base_is_the_world_estimates_from_keypoints():
    """Learned with nothing of the still scene tracked: the base has no keypoints, its pose is still known."""
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)])
    moving = np.flatnonzero(m.label != 0)
    tracks = Tracks3D.create(m.tracks.points[:, moving], m.tracks.visible[:, moving])
    learned = learn(tracks)
    model = build_model(learned, tracks, [])
    assert model.doc["bodies"][0]["keypoints"] == 0
    k = 41
    body = client(model).post("/v1/estimate/keypoints", json={"points": keypoint_rows(tracks.points[k])}).json()
    for i in range(2):
        sign = 1.0 if np.nansum(learned.joint_values[:, i] * m.values[:, i]) >= 0 else -1.0
        assert abs(sign * body["position"][i] - m.values[k, i]) < math.radians(0.3)
    assert body["bodies_missing"] == [] and body["bodies_found"] == {str(b["id"]): True for b in model.doc["bodies"]}
