"""One gateway serving several mechanisms (issue 23, part 3) through TestClient, each with a model store of its
own as ``obik serve`` has: ``GET /v1/mechanisms`` lists them, each answers under ``/v1/mechanisms/{name}/``, the
un-prefixed routes stay the default one's, a rollback of one leaves the other alone, bad names get 404 or 422
naming the problem, and bad ``API_MECHANISMS`` stop the api before it starts."""

import os
import subprocess
import sys

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.api.app import create_app
from services.api.gateway import ModelHolder
from services.api.mechanisms import Mechanism
from services.api.registry import LocalRegistry
from services.api.settings import ApiSettings
from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from shared import topics
from tests.conftest import keypoint_rows
from tests.faults.test_registry_store import versions
from tests.unit.structure.synthetic import Joint, chain

ARM = [Joint("revolute", (0, 0, 1), (0, 0, 0.15))]
CRANE = [Joint("revolute", (0, 0, 1), (0, 0, 0.1)), Joint("prismatic", (1, 0, 0), amplitude=0.1)]


@pytest.fixture(scope="module")
def learned():
    """Two mechanisms' truth and model: a one-joint arm and a two-joint crane."""
    out = {}
    for name, joints in (("arm", ARM), ("crane", CRANE)):
        m = chain(joints)
        out[name] = (m, build_model(learn(m.tracks), m.tracks, []))
    return out


def gateway(tmp_path, learned):
    """The arm (the default mechanism) and the crane, each with versions v0, v1, v2 of its model (v2 current)."""
    settings = ApiSettings(mechanisms=["arm", "crane"])
    served = {}
    for name in ("arm", "crane"):
        store = ModelStore(tmp_path / name)
        for model in versions(learned[name][1], 3):
            store.save(model)
        holder = ModelHolder(store.load())
        served[name] = (holder, LocalRegistry(store, holder))
    (arm, arm_registry), (crane, crane_registry) = served["arm"], served["crane"]
    others = [Mechanism("crane", crane, registry=crane_registry, keys=topics.mechanism_keys("crane"))]
    return TestClient(create_app(settings, arm, registry=arm_registry, others=others))


def test_each_mechanism_is_listed_and_served_apart(tmp_path, learned):
    c = gateway(tmp_path, learned)
    assert c.get("/v1/mechanisms").json() == {
        "default": "arm",
        "mechanisms": [
            {"name": "arm", "default": True, "keys": "obik", "version": "v2"},
            {"name": "crane", "default": False, "keys": "obik/crane", "version": "v2"},
        ],
    }
    for name, base in (("arm", "/v1"), ("arm", "/v1/mechanisms/arm"), ("crane", "/v1/mechanisms/crane")):
        m, _model = learned[name]
        doc = c.get(base + "/model").json()
        assert doc["state"] == "ready" and len(doc["joints"]) == len(m.joints), base
        answer = c.post(base + "/estimate/keypoints", json={"points": keypoint_rows(m.tracks.points[30])}).json()
        assert len(answer["position"]) == len(m.joints), base
        errors = np.abs(np.abs(answer["position"]) - np.abs(m.values[30]))
        tolerance = [np.deg2rad(1.0) if j.type == "revolute" else 0.002 for j in m.joints]  # rad, m
        assert answer["type"] == [j.type for j in m.joints] and (errors < tolerance).all(), (base, errors)
        assert c.get(base + "/model/urdf").status_code == 200
        assert [v["version"] for v in c.get(base + "/models").json()["versions"]] == ["v2", "v1", "v0"]
    arm_points = keypoint_rows(learned["arm"][0].tracks.points[30])
    r = c.post("/v1/mechanisms/crane/estimate/keypoints", json={"points": arm_points})
    assert r.status_code == 422 and "keypoints" in r.json()["detail"]  # the arm's keypoints are not the crane's


def test_a_rollback_of_one_mechanism_leaves_the_other_alone(tmp_path, learned):
    c = gateway(tmp_path, learned)
    r = c.post("/v1/mechanisms/crane/models/v0/current")
    assert r.status_code == 200 and r.json() == {"version": "v0", "serving": True}
    assert c.get("/v1/mechanisms/crane/model").json()["version"] == "v0"
    assert c.get("/v1/model").json()["version"] == "v2" and c.get("/v1/mechanisms/arm/models").json()["current"] == "v2"
    assert ModelStore(tmp_path / "crane").load().version == "v0" and ModelStore(tmp_path / "arm").load().version == "v2"
    assert c.post("/v1/models/v1/current").json() == {"version": "v1", "serving": True}  # the default one's
    assert c.get("/v1/mechanisms/crane/model").json()["version"] == "v0"


BAD = [
    ("unknown", "/v1/mechanisms/tower/model", 404, "no mechanism 'tower' is served here (served: arm, crane)"),
    ("unknown, estimate", "/v1/mechanisms/tower/estimate/keypoints", 404, "no mechanism 'tower'"),
    ("unknown, rollback", "/v1/mechanisms/tower/models/v0/current", 404, "no mechanism 'tower'"),
    ("dot dot", "/v1/mechanisms/%2E%2E/model", 422, "invalid mechanism '..'"),
    ("hidden", "/v1/mechanisms/.crane/models", 422, "invalid mechanism '.crane'"),
    ("overlong", "/v1/mechanisms/" + "m" * 65 + "/model", 422, "use 1-64 letters"),
    ("overlong, rollback", "/v1/mechanisms/" + "m" * 300 + "/models/v0/current", 422, "use 1-64 letters"),
    ("space", "/v1/mechanisms/cr%20ane/model/urdf", 422, "invalid mechanism 'cr ane'"),
    ("glob", "/v1/mechanisms/*/estimate/keypoints", 422, "invalid mechanism '*'"),
    ("slash", "/v1/mechanisms/crane%2Fx/model", 404, "Not Found"),
    ("unknown version", "/v1/mechanisms/crane/models/v9", 404, "no model version 'v9' is kept"),
]


@pytest.mark.parametrize(("label", "path", "status", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_names_get_a_4xx_naming_the_problem(tmp_path, learned, label, path, status, message):
    c = gateway(tmp_path, learned)
    r = c.post(path, json={"points": []}) if path.endswith(("/current", "/keypoints")) else c.get(path)
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]
    assert c.get("/v1/mechanisms/crane/models").json()["current"] == "v2"  # nothing changed


def test_the_mechanisms_routes_are_documented_and_counted_by_template(tmp_path, learned):
    c = gateway(tmp_path, learned)
    paths = c.get("/openapi.json").json()["paths"]
    estimate = paths["/v1/mechanisms/{mechanism}/estimate"]["post"]
    assert any(p["name"] == "mechanism" and p["in"] == "path" for p in estimate["parameters"])
    assert "/v1/mechanisms" in paths and "/v1/mechanisms/{mechanism}/models/{version}/current" in paths
    r = c.post("/v1/mechanisms/crane/estimate", json={"rgb": 1})
    assert r.status_code == 415 and "takes multipart/form-data" in r.json()["detail"]
    c.get("/v1/mechanisms/crane/model")
    c.get("/v1/mechanisms/tower/model")
    text = c.get("/metrics").text
    assert 'route="/v1/mechanisms/{mechanism}/model",status="200"} 1.0' in text
    assert 'route="/v1/mechanisms/{mechanism}/model",status="404"} 1.0' in text


def test_api_mechanisms_are_validated():
    settings = ApiSettings(mechanisms=["ur5", "crane"], model_dir="m")
    assert settings.keys("ur5") is topics.DEFAULT and settings.keys("crane").root == "obik/crane"
    assert str(settings.mechanism_dir("ur5")) == "m" and str(settings.mechanism_dir("crane")) == "m/mechanisms/crane"
    for names, why in (
        ([], "at least one mechanism"),
        (["a", "a"], "named twice: ['a']"),
        (["a", "../b"], "invalid mechanism '../b'"),
        (["model"], "reserved"),
    ):
        with pytest.raises(ValueError, match=why.replace("[", r"\[").replace("]", r"\]")):
            ApiSettings(mechanisms=names)


@pytest.mark.parametrize(
    ("module", "variable", "value", "message"),
    [
        ("services.api", "API_MECHANISMS", '["arm", "a/b"]', "api: invalid settings: API_MECHANISMS: Value error, "),
        ("services.structure", "STRUCTURE_MECHANISM", "sim", "structure: invalid settings: STRUCTURE_MECHANISM: "),
        ("services.tracker", "TRACKER_MECHANISM", "../up", "tracker: invalid settings: TRACKER_MECHANISM: "),
    ],
)
def test_bad_mechanism_settings_stop_a_service_before_it_starts(module, variable, value, message):
    env = {**os.environ, variable: value, "OBIK_ZENOH_CONNECT": '["tcp/127.0.0.1:9"]'}
    r = subprocess.run([sys.executable, "-m", module], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
