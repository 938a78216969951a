"""The model registry over HTTP through TestClient (issue 23, part 4), on a model store the gateway owns (as
``obik serve`` has): versions listed and fetched, a rollback served at once and after a restart, bad names and
unknown versions answered with a 4xx naming the problem."""

import dataclasses

import pytest
from fastapi.testclient import TestClient

from services.api.app import create_app
from services.api.bus import load_persisted
from services.api.gateway import ModelHolder
from services.api.registry import LocalRegistry
from services.api.settings import ApiSettings
from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from tests.conftest import keypoint_rows
from tests.unit.structure.synthetic import Joint, chain


@pytest.fixture(scope="module")
def mechanism():
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))])
    return m, build_model(learn(m.tracks), m.tracks, [])


def gateway(root, **settings):
    """A gateway over the store at ``root`` as ``obik serve`` starts one: its current model, its registry."""
    store = ModelStore(root, keep=ApiSettings(**settings).max_versions)
    holder = ModelHolder()
    load_persisted(store, holder)
    return TestClient(create_app(ApiSettings(**settings), holder, registry=LocalRegistry(store, holder)))


@pytest.fixture
def kept(tmp_path, mechanism):
    """A store holding v0, v1, v2 (v2 current)."""
    store = ModelStore(tmp_path)
    for i in range(3):
        store.save(dataclasses.replace(mechanism[1], doc={**mechanism[1].doc, "version": f"v{i}"}))
    return tmp_path


def test_versions_are_listed_newest_first_and_fetched(kept):
    c = gateway(kept)
    listed = c.get("/v1/models").json()
    assert listed["current"] == "v2" and listed["keep"] == 20
    assert [(v["version"], v["current"], v["bodies"], v["joints"]) for v in listed["versions"]] == [
        ("v2", True, 2, 1),
        ("v1", False, 2, 1),
        ("v0", False, 2, 1),
    ]
    doc = c.get("/v1/models/v1").json()
    assert doc["version"] == "v1" and doc["format"] == "obik.model/1" and len(doc["joints"]) == 1


def test_a_rollback_is_served_at_once_and_after_a_restart(kept, mechanism):
    m, _ = mechanism
    c = gateway(kept)
    r = c.post("/v1/models/v0/current")
    assert r.status_code == 200 and r.json() == {"version": "v0", "serving": True}
    assert c.get("/v1/model").json()["version"] == "v0" and c.get("/readyz").json()["version"] == "v0"
    answer = c.post("/v1/estimate/keypoints", json={"points": keypoint_rows(m.tracks.points[7])}).json()
    assert answer["model_version"] == "v0"
    listed = c.get("/v1/models").json()
    assert listed["current"] == "v0" and [v["version"] for v in listed["versions"]] == ["v2", "v1", "v0"]
    restarted = gateway(kept)
    assert restarted.get("/v1/model").json()["version"] == "v0"
    assert restarted.post("/v1/models/v2/current").json() == {"version": "v2", "serving": True}  # and forward again
    assert gateway(kept).get("/readyz").json()["version"] == "v2"


BAD = [
    ("unknown", "/v1/models/v9", 404, "no model version 'v9' is kept (3 are, the newest v2)"),
    ("unknown, rollback", "/v1/models/v9/current", 404, "no model version 'v9' is kept"),
    ("dot dot", "/v1/models/%2E%2E", 422, "invalid model version '..'"),
    ("dot dot, rollback", "/v1/models/%2E%2E/current", 422, "invalid model version '..'"),
    ("hidden", "/v1/models/.model", 422, "invalid model version '.model'"),
    ("overlong", "/v1/models/" + "v" * 65, 422, "use 1-64 letters"),
    ("overlong, rollback", "/v1/models/" + "v" * 300 + "/current", 422, "use 1-64 letters"),
    ("space", "/v1/models/v%201", 422, "invalid model version 'v 1'"),
    ("slash", "/v1/models/v0%2Fx", 404, "Not Found"),
    ("glob", "/v1/models/*", 422, "invalid model version '*'"),
]


@pytest.mark.parametrize(("name", "path", "status", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_versions_get_a_4xx_naming_the_problem(kept, name, path, status, message):
    c = gateway(kept)
    r = c.post(path) if path.endswith("/current") else c.get(path)
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]
    assert c.get("/v1/model").json()["version"] == "v2"  # nothing changed


def test_a_damaged_version_is_a_409_and_stays_unserved(kept):
    (kept / "keypoints-v1.npz").write_bytes(b"not an npz")
    c = gateway(kept)
    r = c.post("/v1/models/v1/current")
    assert r.status_code == 409 and "cannot be read" in r.json()["detail"]
    assert c.get("/v1/model").json()["version"] == "v2" and gateway(kept).get("/readyz").json()["version"] == "v2"


def test_without_a_registry_the_routes_say_so(mechanism):
    c = TestClient(create_app(ApiSettings(), ModelHolder(mechanism[1])))
    for r in (c.get("/v1/models"), c.get("/v1/models/v0"), c.post("/v1/models/v0/current")):
        assert r.status_code == 503 and "no model registry" in r.json()["detail"]


def test_the_routes_are_documented_guarded_and_counted_by_template(kept):
    paths = gateway(kept).get("/openapi.json").json()["paths"]
    rollback = paths["/v1/models/{version}/current"]["post"]
    assert {"200", "202", "404", "409", "422", "503"} <= set(rollback["responses"])
    assert "rollback" in rollback["description"] and "/v1/models" in paths and "/v1/models/{version}" in paths
    assert gateway(kept, api_key="k").get("/v1/models").status_code == 401
    c = gateway(kept)
    c.get("/v1/models/v1")
    c.get("/v1/models/v9")
    text = c.get("/metrics").text
    assert 'route="/v1/models/{version}",status="200"} 1.0' in text
    assert 'route="/v1/models/{version}",status="404"} 1.0' in text
