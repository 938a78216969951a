"""The docker compose stack as a user runs it (``compose.yaml``), with the test override (``compose.test.yaml``:
host networking, everything on 127.0.0.1, the Python router): a learning run from the sim through the tracker and
structure to the api, held-out image sets posted over HTTP and checked against ground truth, the same estimates on
``obik/joints``, the api serving on while the structure container is killed and while the router is down, and
``down -v`` leaving nothing behind; two estimate workers sharing the api's image sets, one killed under load
without a request lost. Beside the UR5 (the default mechanism), the stack's second mechanism, the zoo's
planar 2R arm (its own sim, tracker and structure containers on ``obik/planar2r/...``), is learned twice over its
routes, estimated at the same time as the UR5 on held-out image sets, rolled back to its first version over HTTP
(the UR5's untouched) and served again, both versions, by the restarted api.

Needs a Docker engine and the built image (``.ci/run`` makes both); skipped without them, failed instead when
``OBIK_COMPOSE_REQUIRED=1`` (CI)."""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import threading
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml

from services.demo import held_out_simulation
from services.sim.ground_truth import ground_truth_doc
from services.sim.recorder import record
from services.sim.scene import zoo_mjcf
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from shared import codec, topics
from shared.bus import BusSettings, alive_services, open_session
from shared.dataset import Dataset
from shared.messages import FrameSet, JointState, ModelMessage, RunStatus
from shared.model_channel import fetch_latest
from tests.conftest import free_port, image_set_files, wait_for

pytestmark = [pytest.mark.compose, pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SERVICES = ("router", "sim", "tracker", "structure", "api")
ESTIMATORS = ("estimator-1", "estimator-2")  # the estimate workers' containers (their API_WORKER_IDs: 1, 2)
IMAGE = os.environ.get("OBIK_IMAGE", "obik:latest")
TRAJECTORY = "single:shoulder_lift"
# the second mechanism (compose.yaml): its containers, its routes, its learning runs (both at 256x192: the first a
# shorter one, the version to roll back to; still frames to spare: a loaded tracker loses frames, which go out
# drop-on-congestion, and learning needs 5 still ones) and its held-out motion
ARM = "planar2r"
ARM_SERVICES = {"sim": "sim-planar2r", "tracker": "tracker-planar2r", "structure": "structure-planar2r"}
ARM_ROUTES = f"/v1/mechanisms/{ARM}"
ARM_SIZE = (256, 192)
ARM_RUNS = (
    {"trajectory": "multisine", "frames": 30, "static_frames": 24},
    {"trajectory": "multisine", "frames": 48, "static_frames": 24},
)
ARM_LOOK_SEED = 0  # the learning runs' seed (LearnRequest's default): the generated textures the model saw
# held-out joint errors (deg): median, p95. The arm's median is looser than the UR5's: a pixel of its 256x192
# images spans 2.5 times the angle (its elbow measured 0.59 / 0.96 on a loaded machine, frames lost in learning)
LIMITS_DEG = {"ur5": (0.5, 2.0), ARM: (1.0, 2.0)}


@dataclass(frozen=True)
class Stack:
    project: str
    file: Path
    api: str
    zenoh: str
    secrets: Path  # where the operator's password is copied out of the bus volume

    def compose(self, *args: str, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
        cmd = ["docker-compose", "-p", self.project, "-f", str(self.file), *args]
        return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=timeout)

    def state(self, service: str) -> str:
        """``healthy``, ``starting``, ``unhealthy``, ``exited``, ... of the service's container."""
        ids = self.compose("ps", "-q", service).stdout.split()
        if not ids:
            return "absent"
        fmt = '{{if .State.Health}}{{if eq .State.Status "running"}}{{.State.Health.Status}}{{else}}{{.State.Status}}{{end}}{{else}}{{.State.Status}}{{end}}'
        return subprocess.run(["docker", "inspect", "-f", fmt, ids[0]], capture_output=True, text=True).stdout.strip()

    def healthy(self, *services: str, timeout_s: float = 120) -> None:
        ok = wait_for(lambda: all(self.state(s) == "healthy" for s in services), timeout_s, interval_s=1.0)
        assert ok, {s: self.state(s) for s in services} | {"logs": self.compose("logs", "--tail=20").stdout[-4000:]}

    def bus(self) -> BusSettings:
        """The bus as the operator joins it (the bus is secured: shared.access)."""
        password = self.secrets / "operator.password"
        if not password.exists():
            out = self.compose("run", "--rm", "--no-deps", "-T", "bus-setup", "cat", "/data/bus/operator.password")
            self.secrets.mkdir(parents=True, exist_ok=True)
            password.write_text(out.stdout.strip())
        return BusSettings(connect=[self.zenoh], connect_timeout_ms=5000, user="operator", password_file=password)


def _unavailable() -> str | None:
    if shutil.which("docker-compose") is None:
        return "docker-compose is not installed"
    if subprocess.run(["docker", "info"], capture_output=True).returncode != 0:
        return "no Docker engine is running"
    if subprocess.run(["docker", "image", "inspect", IMAGE], capture_output=True).returncode != 0:
        return f"image {IMAGE} is not built (docker-compose -f compose.yaml -f compose.test.yaml build)"
    return None


def _render(out: Path, env: dict[str, str]) -> Path:
    """compose.yaml with compose.test.yaml, as one file. Published ports are dropped where a service is on the
    host network: docker refuses both together, and compose v1 (Debian's) cannot remove a list in an override."""
    files = ["-f", str(ROOT / "compose.yaml"), "-f", str(ROOT / "compose.test.yaml")]
    text = subprocess.run(["docker-compose", *files, "config"], env=env, capture_output=True, text=True, check=True)
    doc = yaml.safe_load(text.stdout)
    for service in doc["services"].values():
        if service.get("network_mode") == "host":
            service.pop("ports", None)
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if why := _unavailable():
        if os.environ.get("OBIK_COMPOSE_REQUIRED") == "1":
            pytest.fail(why)
        pytest.skip(why)
    zenoh_port, api_port = free_port(), free_port()
    env = {
        **os.environ,
        "OBIK_TEST_ZENOH_PORT": str(zenoh_port),
        "OBIK_TEST_API_PORT": str(api_port),
        # the simulator live beside the learning run, moving as the learning run does (a model of it scores it)
        "SIM_LIVE": "true",
        "SIM_FPS": "10",
        "SIM_LIVE_TRAJECTORY": TRAJECTORY,
        "PLANAR2R_SIM_WIDTH": str(ARM_SIZE[0]),
        "PLANAR2R_SIM_HEIGHT": str(ARM_SIZE[1]),
    }
    file = _render(tmp_path_factory.mktemp("compose") / "compose.yaml", env)
    s = Stack(
        f"obiktest{os.getpid()}",
        file,
        f"http://127.0.0.1:{api_port}",
        f"tcp/127.0.0.1:{zenoh_port}",
        tmp_path_factory.mktemp("secrets"),
    )
    try:
        s.compose("up", "-d", "--no-build")
        # eleven containers starting at once: on 2 loaded cores the simulators' start took over 2 min here
        s.healthy(*SERVICES, *ARM_SERVICES.values(), *ESTIMATORS, timeout_s=300)
        yield s
    finally:
        s.compose("down", "-v", "--remove-orphans", check=False)


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def _model_state(stack: Stack, routes: str = "/v1") -> dict:
    try:
        return _get(stack.api + routes + "/model")
    except OSError:
        return {}


def _versions(stack: Stack) -> dict[str, str | None]:
    """Each mechanism's current model version, as ``GET /v1/mechanisms`` lists them."""
    return {m["name"]: m["version"] for m in _get(stack.api + "/v1/mechanisms")["mechanisms"]}


def _learn(stack: Stack, routes: str, body: dict) -> str:
    """The run id of a learning run started over ``routes``."""
    r = httpx.post(stack.api + routes + "/learn", json=body, timeout=30)
    assert r.status_code == 202, r.text
    return r.json()["run_id"]


@pytest.fixture(scope="module")
def learned(stack):
    """A learning run started over HTTP, as a user would: the model the api serves when it is done."""
    _learn(stack, "/v1", {"trajectory": TRAJECTORY, "frames": 60, "static_frames": 12})
    assert wait_for(lambda: _model_state(stack).get("state") == "ready", 400, interval_s=2.0), (
        _model_state(stack),
        stack.compose("logs", "--tail=30").stdout[-6000:],
    )
    return _model_state(stack)


@pytest.fixture(scope="module")
def arm_learned(stack, learned) -> list[dict]:
    """The second mechanism's models, learned over its routes: the first learning run's (what a rollback returns
    to), then the second's (current)."""
    models: list[dict] = []
    for body in ARM_RUNS:
        run_id = _learn(stack, ARM_ROUTES, body)  # one after the other, after the UR5's: on 2 cores a loaded
        # tracker loses frames (they go out drop-on-congestion), and a run with too few still ones fails
        earlier = models[-1]["version"] if models else None

        def done(run_id=run_id, earlier=earlier) -> bool:
            state = _model_state(stack, ARM_ROUTES)
            if state.get("last_failure", {}).get("run_id") == run_id:
                logs = stack.compose("logs", "--tail=40", *ARM_SERVICES.values()).stdout[-8000:]
                pytest.fail(f"{ARM}'s run {run_id} failed: {state['last_failure']}\n{logs}")
            return state.get("state") == "ready" and state.get("version") != earlier

        assert wait_for(done, 300, interval_s=2.0), (
            _model_state(stack, ARM_ROUTES),
            stack.compose("logs", "--tail=30", *ARM_SERVICES.values()).stdout[-6000:],
        )
        models.append(_model_state(stack, ARM_ROUTES))
    return models


@pytest.fixture(scope="module")
def arm_held_out(tmp_path_factory, arm_learned):
    """A held-out motion of the second mechanism (another seed), rendered here by the product's simulator as its
    learning runs were: with the current model's cameras (its rig) and the look of the runs' seed."""
    root = tmp_path_factory.mktemp("arm")
    rig = root / "rig.yaml"
    rig.write_text(yaml.safe_dump({"cameras": arm_learned[-1]["cameras"]}))
    return Dataset.open(record(held_out_simulation(zoo_mjcf(ARM), rig, 12, 7, ARM_LOOK_SEED), root / "ds"))


@pytest.fixture(scope="module")
def rolled_back(stack, learned, arm_learned) -> dict[str, str]:
    """The second mechanism made to serve its first version again over HTTP: each mechanism's version after it."""
    first = arm_learned[0]["version"]
    r = httpx.post(stack.api + f"{ARM_ROUTES}/models/{first}/current", timeout=30)
    assert r.status_code == 200 and r.json() == {"version": first, "serving": True}, r.text
    return {"ur5": learned["version"], ARM: first}


@pytest.fixture(scope="module")
def held_out(tmp_path_factory, learned):
    """Frames of the same motion with another seed, rendered here (same scene, so the same default cameras)."""
    sim = Simulation.prepare(SimConfig(trajectory=TRAJECTORY, frames=12, seed=7))
    ds = Dataset.open(record(sim, tmp_path_factory.mktemp("held") / "ds"))
    for cam in learned["cameras"]:
        mine = ds.camera(cam["id"])
        assert np.allclose(mine.K.ravel(), np.ravel(cam["K"])), cam["id"]
        assert np.allclose(mine.T_world_cam.ravel(), np.ravel(cam["T_world_cam"])), cam["id"]
    return ds


def _ground_truth(ds: Dataset) -> dict:
    return json.loads((ds.root / "ground_truth.json").read_text())


def test_the_stack_is_on_the_bus_and_not_ready_before_learning(stack):
    with open_session(stack.bus()) as session:
        assert set(SERVICES) <= set(alive_services(session))
        assert set(ARM_SERVICES) <= set(alive_services(session, keys=topics.mechanism_keys(ARM)))
    assert _versions(stack) == {"ur5": None, ARM: None}
    assert _get(stack.api + "/healthz") == {"status": "ok"}
    assert httpx.get(stack.api + "/readyz").status_code == 503
    assert _model_state(stack)["state"] == "none"


def test_learned_model_estimates_held_out_frames(stack, learned, held_out):
    assert learned["joints"] and learned["joints"][0]["type"] == "revolute"
    truths = [t for t in ev.truth_from_ground_truth(_ground_truth(held_out)) if t.name == "shoulder_lift"]
    ((i, truth),) = ev.match_by_geometry(learned["joints"], truths).items()
    got: queue.Queue = queue.Queue()
    with open_session(stack.bus()) as session:

        def on_joints(sample) -> None:
            state = json.loads(sample.payload.to_bytes())
            if state.get("stamp") is None:  # an image set's, not the live follower's (those carry their frame's stamp)
                got.put(state)

        sub = session.declare_subscriber(topics.JOINTS, on_joints)
        answers = []
        with httpx.Client(timeout=30) as client:
            for k in range(held_out.frames):
                r = client.post(
                    stack.api + "/v1/estimate",
                    files=image_set_files(held_out, k),
                    headers={"X-Obik-Stream": "held-out"},
                )
                assert r.status_code == 200, r.text
                answers.append(r.json())
        published = [got.get(timeout=10) for _ in answers]
        sub.undeclare()
    assert [p["position"] for p in published] == [a["position"] for a in answers]
    values = np.array([np.nan if a["position"][i] is None else a["position"][i] for a in answers])
    errors = np.degrees(ev.value_error(truth.values, values))
    assert np.isfinite(errors).mean() >= 0.8, errors
    assert np.nanmedian(errors) < 0.5 and np.nanpercentile(errors, 95) < 2.0, errors


def test_the_live_stream_follows_the_simulators_ground_truth(stack, learned):
    """The api follows the live simulator's frame sets with the learned model: one JointState per frame set on
    obik/joints (stamp, seq), scored against the truth riding beside the frames."""
    sim = Simulation.prepare(SimConfig(trajectory=TRAJECTORY, frames=2))  # the built-in arm, its home pose first
    doc = ground_truth_doc(sim.scene, sim.qpos, 30.0)
    ((i, truth),) = ev.match_by_geometry(
        learned["joints"], [t for t in ev.truth_from_ground_truth(doc) if t.name == "shoulder_lift"]
    ).items()
    sign = 1.0 if np.dot(learned["joints"][i]["axis"], truth.axis) >= 0 else -1.0
    j = [x["name"] for x in doc["joints"]].index("shoulder_lift")
    home = doc["qpos"][0][j]  # the learning run's reference configuration
    states: list[JointState] = []
    true: dict[int, float] = {}

    def on_frames(sample) -> None:
        frames = codec.decode(sample.payload.to_bytes(), FrameSet)
        true[frames.seq] = float(frames.truth.values[j])

    with open_session(stack.bus()) as session:
        subs = [
            session.declare_subscriber(
                topics.JOINTS, lambda s: states.append(codec.decode(s.payload.to_bytes(), JointState))
            ),
            session.declare_subscriber(topics.SIM_LIVE, on_frames),
        ]
        assert wait_for(lambda: sum(s.seq in true for s in list(states)) >= 20, 120, interval_s=1.0), len(states)
        for sub in subs:
            sub.undeclare()
    scored = [(s.position[i], true[s.seq] - home) for s in list(states) if s.seq in true]
    errors = np.degrees([np.inf if e is None else abs(sign * e - t) for e, t in scored])
    assert np.median(errors) < 0.5, errors
    assert np.ptp([t for _, t in scored]) > np.radians(2), "the live arm moved while scored"


def test_the_bus_refuses_whom_it_does_not_know_and_what_a_user_does_not_own(stack, learned):
    with pytest.raises(Exception, match="connect"):  # no credentials: no session at all
        open_session(BusSettings(connect=[stack.zenoh], connect_timeout_ms=3000))
    forged = ModelMessage(dict(json.loads(json.dumps(learned)), version="forged"), b"")
    got: queue.Queue = queue.Queue()
    # the operator, who may start runs but not publish models (a second session listens: a session's own
    # subscribers would get its puts without the router)
    with open_session(stack.bus()) as listener, open_session(stack.bus()) as session:
        sub = listener.declare_subscriber(topics.MODEL, lambda s: got.put(s.payload.to_bytes()))
        session.put(topics.MODEL, codec.encode(forged))
        session.put(topics.run_status("structure"), codec.encode(RunStatus("forged", "structure", "running", "x")))
        with pytest.raises(queue.Empty):
            got.get(timeout=3)
        sub.undeclare()
    state = _model_state(stack)
    assert state["version"] == learned["version"] and state["state"] == "ready"


def _estimates(stack: Stack, routes: str, ds: Dataset, stream: str) -> list[dict]:
    """Every image set of ``ds`` posted in order on ``stream`` to the estimate route under ``routes``."""
    answers = []
    with httpx.Client(timeout=60) as client:
        for k in range(ds.frames):
            r = client.post(
                stack.api + routes + "/estimate", files=image_set_files(ds, k), headers={"X-Obik-Stream": stream}
            )
            assert r.status_code == 200, (routes, k, r.text)
            answers.append(r.json())
    return answers


def _errors_deg(model: dict, ds: Dataset, answers: list[dict], names: set[str]) -> dict[str, np.ndarray]:
    """Per true joint of ``names``, the answers' errors (deg) against the ground truth of ``ds``: each learned joint
    matched to the true one by its axis (NaN where a joint was not estimated)."""
    truths = [t for t in ev.truth_from_ground_truth(_ground_truth(ds)) if t.name in names]
    matched = ev.match_by_geometry(model["joints"], truths)
    assert {t.name for t in matched.values()} == names, (model["joints"], names)
    out = {}
    for i, truth in matched.items():
        values = np.array([np.nan if a["position"][i] is None else a["position"][i] for a in answers])
        out[truth.name] = np.degrees(ev.value_error(truth.values, values))
    return out


def test_two_mechanisms_estimate_at_once(stack, learned, held_out, arm_learned, arm_held_out):
    """The UR5 on the default routes and the planar arm on its own, held-out image sets of both posted at the same
    time: each answered by its own current model, the UR5's as accurately as alone (above)."""
    arm = arm_learned[-1]
    assert [j["type"] for j in arm["joints"]] == ["revolute", "revolute"], arm["joints"]
    assert _versions(stack) == {"ur5": learned["version"], ARM: arm["version"]}
    answers: dict[str, list[dict]] = {}
    jobs = {"ur5": ("/v1", held_out), ARM: (ARM_ROUTES, arm_held_out)}

    def run(name: str) -> None:
        routes, ds = jobs[name]
        answers[name] = _estimates(stack, routes, ds, f"both-{name}")

    threads = [threading.Thread(target=run, args=(name,)) for name in jobs]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=300)
    assert set(answers) == set(jobs), "an estimating client failed (its assertion above)"
    scored = {
        "ur5": _errors_deg(learned, held_out, answers["ur5"], {"shoulder_lift"}),
        ARM: _errors_deg(arm, arm_held_out, answers[ARM], {"shoulder", "elbow"}),
    }
    for name, model in (("ur5", learned), (ARM, arm)):
        assert {a["model_version"] for a in answers[name]} == {model["version"]}, name
        for joint, errors in scored[name].items():
            assert np.isfinite(errors).mean() >= 0.8, (name, joint, errors)
            median, p95 = LIMITS_DEG[name]
            assert np.nanmedian(errors) < median and np.nanpercentile(errors, 95) < p95, (name, joint, errors)


def test_a_killed_estimate_worker_loses_no_request(stack, learned, held_out):
    """Four clients on streams of their own post the held-out image sets, shared by the two estimate workers; one
    worker is killed under the load: every request is answered, accurately, by the other from then on; started
    again, it takes its share back."""
    truths = [t for t in ev.truth_from_ground_truth(_ground_truth(held_out)) if t.name == "shoulder_lift"]
    ((i, truth),) = ev.match_by_geometry(learned["joints"], truths).items()
    answers: dict[str, list[tuple[int, int, str | None, float | None]]] = {}
    files = [image_set_files(held_out, k) for k in range(held_out.frames)]

    def client(stream: str) -> None:
        out = answers.setdefault(stream, [])
        with httpx.Client(timeout=60) as c:
            for k in [*range(held_out.frames), *range(held_out.frames - 1, -1, -1)]:
                r = c.post(stack.api + "/v1/estimate", files=files[k], headers={"X-Obik-Stream": stream})
                value = r.json()["position"][i] if r.status_code == 200 else None
                out.append((k, r.status_code, r.headers.get("X-Obik-Worker"), value))

    streams = [f"worker-load-{n}" for n in range(4)]
    threads = [threading.Thread(target=client, args=(s,)) for s in streams]
    for th in threads:
        th.start()
    assert wait_for(lambda: sum(map(len, answers.values())) >= 12, 120, interval_s=0.1)
    stack.compose("kill", "-s", "SIGKILL", "estimator-1")
    for th in threads:
        th.join(timeout=600)
    for stream in streams:
        run = answers[stream]
        assert [code for _, code, _, _ in run] == [200] * 2 * held_out.frames, (stream, run)
        assert run[-1][2] == "2", (stream, run)  # after the kill, the other worker answers every stream
        values = np.array([np.nan if v is None else v for _, _, _, v in run])
        errors = np.degrees(ev.value_error(truth.values[[k for k, _, _, _ in run]], values))
        assert np.isfinite(errors).mean() >= 0.8 and np.nanmedian(errors) < 0.5, (stream, errors)
    assert {w for run in answers.values() for _, _, w, _ in run} == {"1", "2"}  # both had streams before
    stack.compose("start", "estimator-1")
    stack.healthy("estimator-1")

    def both_answer() -> bool:
        seen = set()
        for n in range(8):
            r = httpx.post(
                stack.api + "/v1/estimate", files=files[0], headers={"X-Obik-Stream": f"back-{n}"}, timeout=60
            )
            seen.add(r.headers.get("X-Obik-Worker"))
        return seen == {"1", "2"}

    assert wait_for(both_answer, 30, interval_s=1.0)


def test_a_rollback_of_one_mechanism_leaves_the_other_alone(
    stack, learned, held_out, arm_learned, arm_held_out, rolled_back
):
    first, second = (m["version"] for m in arm_learned)
    listed = _get(stack.api + ARM_ROUTES + "/models")["versions"]
    assert {v["version"]: v["current"] for v in listed} == {first: True, second: False}, listed
    assert _versions(stack) == rolled_back
    assert _model_state(stack)["version"] == learned["version"]
    assert [v["version"] for v in _get(stack.api + "/v1/models")["versions"]] == [learned["version"]]
    r = httpx.post(stack.api + f"/v1/models/{first}/current", timeout=30)  # not one of the UR5's versions
    assert r.status_code == 404 and f"no model version '{first}'" in r.json()["detail"], r.text
    # estimates: the arm's by its first version, the UR5's by its own as before
    arm = httpx.post(stack.api + ARM_ROUTES + "/estimate", files=image_set_files(arm_held_out, 0), timeout=60).json()
    assert arm["model_version"] == first, arm
    ur5 = httpx.post(stack.api + "/v1/estimate", files=image_set_files(held_out, 0), timeout=60).json()
    assert ur5["model_version"] == learned["version"], ur5


def test_api_serves_on_without_structure_and_without_router(stack, learned, held_out, rolled_back):
    version = learned["version"]
    stack.compose("kill", "-s", "SIGKILL", "structure")
    assert stack.state("structure") == "exited"
    assert _model_state(stack)["version"] == version
    r = httpx.post(stack.api + "/v1/estimate", files=image_set_files(held_out, 3), timeout=30)
    assert r.status_code == 200 and r.json()["model_version"] == version, r.text

    # restarted, the structure service serves its last good model again from its volume
    stack.compose("start", "structure")
    stack.healthy("structure")
    with open_session(stack.bus()) as session:
        latest = fetch_latest(session)
        assert latest is not None and latest.model["version"] == version

    # the api restarted while the router is down serves the models it persisted: each mechanism's current one
    stack.compose("stop", "router")
    stack.compose("restart", "api")
    assert wait_for(lambda: _model_state(stack).get("version") == version, 60, interval_s=1.0)
    assert _versions(stack) == rolled_back
    stack.compose("start", "router")
    stack.healthy(*SERVICES, *ARM_SERVICES.values())
    assert _versions(stack) == rolled_back  # and so does the bus, the structure services' current versions


def test_down_removes_everything(stack):
    stack.compose("down", "-v", "--remove-orphans")
    label = f"label=com.docker.compose.project={stack.project}"
    for kind in (["ps", "-a"], ["volume", "ls"], ["network", "ls"]):
        left = subprocess.run(["docker", *kind, "-q", "--filter", label], capture_output=True, text=True).stdout
        assert left.strip() == "", (kind, left)
