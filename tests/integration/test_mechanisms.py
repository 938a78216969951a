"""Two mechanisms served by one stack (issue 23, part 3): a Zenoh router on 127.0.0.1, a structure service per
mechanism (in-process) and one api process (``python -m services.api``, real uvicorn) serving both. The default
mechanism ("arm", the zoo's planar 2R arm) learns on ``obik/tracker/tracks``, the gantry crane on
``obik/gantry/tracker/tracks``, each from the simulator's ground-truth point tracks (no rendering). Estimates on
both at once answer each one's true joint values and go out on each one's ``.../joints``; a rollback of the
gantry leaves the arm alone; a restarted api serves the same versions."""

import threading

import httpx
import numpy as np
import pytest

from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.service import StructureService
from services.structure.settings import StructureSettings
from services.structure.store import ModelStore
from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.messages import JointState, TrackSet
from shared.service import Stop
from tests.conftest import free_port, keypoint_rows, wait_for
from tests.integration.api_process import ApiProcess
from tests.unit.structure.synthetic import Joint, chain
from tests.unit.structure.test_zoo import STATIC_FRAMES, zoo_tracks

pytestmark = pytest.mark.integration

ZOO = {"arm": "planar2r", "gantry": "gantry"}  # the api's mechanisms (arm the default one) -> the zoo's
FRAMES = (10, 45, 80, 115)  # motion frames estimated
TOLERANCE = {"revolute": np.deg2rad(1.0), "prismatic": 0.003}  # rad, m


class Api(ApiProcess):
    """The api serving both mechanisms."""

    def __init__(self, endpoint: str, model_dir, port: int) -> None:
        super().__init__(endpoint, model_dir, port, API_MECHANISMS='["arm", "gantry"]')

    def versions(self) -> dict[str, str | None]:
        listed = httpx.get(self.url + "/v1/mechanisms", timeout=5).json()["mechanisms"]
        return {m["name"]: m["version"] for m in listed}


def track_set(tracks, run_id: str) -> TrackSet:
    """A run's track set as the tracker publishes it, of ground-truth tracks without cameras."""
    empty_rgb, empty_depth = np.zeros((0, 1, 1, 3), np.uint8), np.zeros((0, 1, 1), np.uint16)
    t = tracks
    return TrackSet(
        run_id, STATIC_FRAMES, [], t.points, t.visible, t.camera, t.descriptors, t.uv, empty_rgb, empty_depth
    )


def joint_errors(answer: dict, truths, k: int) -> np.ndarray:
    """Per joint, the estimate's error against the truth at motion frame ``k`` (an axis learned reversed reverses
    its values: the nearer of the two)."""
    position = np.array(answer["position"], float)
    true = np.array([t.values[k] for t in truths])
    return np.minimum(np.abs(position - true), np.abs(position + true))


def test_one_api_serves_two_mechanisms_apart(tmp_path):
    zoo = {name: zoo_tracks(mechanism) for name, mechanism in ZOO.items()}
    old = chain([Joint("prismatic", (1, 0, 0), amplitude=0.1)])  # a gantry version to roll back to
    old_model = build_model(learn(old.tracks), old.tracks, [])
    ModelStore(tmp_path / "gantry").save(old_model)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = {
        "arm": StructureSettings(model_dir=tmp_path / "arm"),
        "gantry": StructureSettings(mechanism="gantry", model_dir=tmp_path / "gantry"),
    }
    keys = {name: s.keys for name, s in settings.items()}
    joints: dict[str, list[JointState]] = {"arm": [], "gantry": []}
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as router:
        stop = Stop()
        services = [StructureService(router, s, stop) for s in settings.values()]
        subs = [
            router.declare_subscriber(
                keys[name].joints,
                lambda s, name=name: joints[name].append(codec.decode(s.payload.to_bytes(), JointState)),
            )
            for name in joints
        ]
        api = Api(endpoint, tmp_path / "api", free_port())
        try:
            assert wait_for(lambda: api.versions() == {"arm": None, "gantry": old_model.version}, 20), api.versions()
            for name in ZOO:  # a learning run each, on its own keys
                router.put(keys[name].tracks, codec.encode(track_set(zoo[name].tracks, f"run-{name}")))
            assert wait_for(
                lambda: None not in api.versions().values() and api.versions()["gantry"] != old_model.version, 60
            )
            learned = api.versions()
            assert ModelStore(tmp_path / "arm").load().version == learned["arm"]
            assert ModelStore(tmp_path / "gantry").load().version == learned["gantry"]

            answers: dict[str, list[dict]] = {"arm": [], "gantry": []}

            def estimate(name: str, base: str) -> None:
                with httpx.Client(base_url=api.url + base, timeout=30) as c:
                    for k in FRAMES:
                        points = keypoint_rows(zoo[name].tracks.points[STATIC_FRAMES + k])
                        answers[name].append(c.post("/estimate/keypoints", json={"points": points}).json())

            workers = [
                threading.Thread(target=estimate, args=("arm", "/v1")),  # the default mechanism's routes
                threading.Thread(target=estimate, args=("gantry", "/v1/mechanisms/gantry")),
            ]
            for w in workers:
                w.start()
            for w in workers:
                w.join(timeout=60)
            for name in ZOO:
                truths = zoo[name].truths
                assert [a["model_version"] for a in answers[name]] == [learned[name]] * len(FRAMES), answers[name]
                assert answers[name][0]["type"] == [t.type for t in truths], answers[name][0]
                limit = [TOLERANCE[t.type] for t in truths]
                for k, answer in zip(FRAMES, answers[name], strict=True):
                    assert (joint_errors(answer, truths, k) < limit).all(), (name, k, answer["position"])
                # each estimate on its mechanism's key only
                assert wait_for(lambda name=name: len(joints[name]) == len(FRAMES), 10), joints[name]
                assert {j.model_version for j in joints[name]} == {learned[name]}
            arm_points = keypoint_rows(zoo["arm"].tracks.points[STATIC_FRAMES])
            r = httpx.post(api.url + "/v1/mechanisms/gantry/estimate/keypoints", json={"points": arm_points})
            assert r.status_code == 422 and "keypoints" in r.json()["detail"]
            r = httpx.get(api.url + "/v1/mechanisms/crane/model")
            assert r.status_code == 404 and "no mechanism 'crane'" in r.json()["detail"]

            # a rollback of the gantry, over HTTP and its structure service's bus keys
            listed = httpx.get(api.url + "/v1/mechanisms/gantry/models").json()
            assert [v["version"] for v in listed["versions"]] == [learned["gantry"], old_model.version]
            assert [v["version"] for v in httpx.get(api.url + "/v1/models").json()["versions"]] == [learned["arm"]]
            r = httpx.post(api.url + f"/v1/mechanisms/gantry/models/{old_model.version}/current", timeout=10)
            assert r.status_code == 200 and r.json() == {"version": old_model.version, "serving": True}, r.text
            assert api.versions() == {"arm": learned["arm"], "gantry": old_model.version}
            assert ModelStore(tmp_path / "gantry").load().version == old_model.version
            assert ModelStore(tmp_path / "arm").load().version == learned["arm"]
            r = httpx.post(api.url + f"/v1/models/{old_model.version}/current", timeout=10)  # not the arm's
            assert r.status_code == 404 and f"no model version '{old_model.version}'" in r.json()["detail"]

            # a learning run asked of the gantry's simulator (a stand-in that takes it), none of the arm's
            asked = []
            sim = router.declare_queryable(
                keys["gantry"].sim_control, lambda q: (asked.append(q.payload.to_bytes()), q.reply(q.key_expr, b"{}"))
            )
            r = httpx.post(api.url + "/v1/mechanisms/gantry/learn", json={"frames": 20}, timeout=10)
            assert r.status_code == 202 and r.json()["run_id"].encode() in asked[0], r.text
            assert httpx.get(api.url + "/v1/mechanisms/gantry/model").json()["state"] == "learning"
            r = httpx.post(api.url + "/v1/learn", json={"frames": 20}, timeout=10)
            assert r.status_code == 503 and "no simulator on the bus" in r.json()["detail"], r.text
            assert httpx.get(api.url + "/v1/model").json()["state"] == "ready" and len(asked) == 1
            sim.undeclare()

            api.stop()  # restarted, the api serves each mechanism's version from its own store
            api = Api(endpoint, tmp_path / "api", free_port())
            assert api.versions() == {"arm": learned["arm"], "gantry": old_model.version}
        finally:
            api.stop()
            stop.set()
            for service in services:
                service.close()
            for sub in subs:
                sub.undeclare()


def test_a_mechanisms_simulator_answers_on_its_keys_only(tmp_path):
    """``SIM_MECHANISM``: the simulator takes learning runs on ``obik/<mechanism>/sim/control`` and no other."""
    from services.sim.service import SimService
    from services.sim.settings import SimSettings
    from shared.messages import LearnRequest
    from shared.runs import request_run

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusSettings(mode="router", connect=[], listen=[endpoint])) as router:
        sim = SimService(router, SimSettings(mechanism="gantry", dataset_root=tmp_path))
        try:
            with open_session(BusSettings(connect=[endpoint])) as operator:
                stop = LearnRequest(run_id="r", action="stop")
                assert request_run(operator, stop, 3.0, topics.mechanism_keys("gantry")) is None
                assert request_run(operator, stop, 1.0) == "no simulator on the bus"
                assert request_run(operator, stop, 1.0, topics.mechanism_keys("arm")) == "no simulator on the bus"
        finally:
            sim.close()
