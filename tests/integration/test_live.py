"""Live mode over a real local stack on 127.0.0.1 (router, the sim with ``SIM_LIVE``, the api with a learned
planar 2R model): the estimates on ``obik/joints`` scored against the ground truth riding beside the frames, bad
joint commands refused on the bus without moving the arm out of range, and the ICINCO servo closed over the bus
on estimates from the rendered images, its final error checked against the simulator's joint values."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from services import stack
from services.control.servo import ServoConfig, ServoError, SimLink, servo
from services.sim.recorder import record
from services.sim.scene import zoo_mjcf
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from services.structure.learn import learn
from services.structure.model import build_model
from services.structure.store import ModelStore
from services.tracker.pipeline import TrackConfig, track_dataset
from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.dataset import Dataset, depth_to_mm
from shared.messages import FrameSet, JointState
from tests.conftest import free_port, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]

WIDTH, HEIGHT = 320, 240


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """A planar 2R model learned from a rendered recording (oracle tracks with 0.3 mm noise, to keep the test
    short; estimates come from images all the same), its rig, and per learned joint the true joint's index and the
    sign between them; the true joint values at the model's reference frame."""
    tmp = tmp_path_factory.mktemp("live")
    sim = Simulation.prepare(SimConfig(mjcf=zoo_mjcf("planar2r"), frames=60, width=WIDTH, height=HEIGHT, seed=1))
    root = record(sim, tmp / "ds")
    ds = Dataset.open(root)
    tracks = track_dataset(ds, TrackConfig(backend="oracle", points_per_camera=400, oracle_noise_mm=0.3))
    reference = {c.id: (ds.rgb(c.id, 0), depth_to_mm(np.nan_to_num(ds.depth(c.id, 0)))) for c in ds.cameras}
    model = ModelStore(tmp / "model").save(build_model(learn(tracks), tracks, list(ds.cameras), reference))
    doc = json.loads((root / "ground_truth.json").read_text())
    truths = ev.truth_from_ground_truth(doc)
    matched = ev.match_by_geometry(model.doc["joints"], truths)
    assert sorted(matched) == [0, 1], "the planar arm's two joints are learned"
    names = [t.name for t in truths]
    pairs = {
        i: (names.index(t.name), 1.0 if np.dot(model.doc["joints"][i]["axis"], t.axis) >= 0 else -1.0)
        for i, t in matched.items()
    }
    return tmp, root / "rig.yaml", pairs, np.asarray(doc["qpos"][0], float)


@pytest.fixture(scope="module")
def live(learned, tmp_path_factory):
    tmp, rig, _, _ = learned
    run = tmp_path_factory.mktemp("stack")
    cfg = stack.StackConfig(run_dir=run / "stack", port=free_port(), timeout_s=60)
    env = {
        "SIM_LIVE": "true",
        "SIM_FPS": "10",
        "SIM_MJCF": str(zoo_mjcf("planar2r")),
        "SIM_RIG": str(rig),
        "SIM_WIDTH": str(WIDTH),
        "SIM_HEIGHT": str(HEIGHT),
        "SIM_LIVE_TRAJECTORY": "multisine",
        "SIM_LIVE_FRAMES": "200",
        "API_PORT": str(free_port()),
        "API_MODEL_DIR": str(tmp / "model"),
        "STRUCTURE_MODEL_DIR": str(run / "structure"),
        "TRACKER_WORK_DIR": str(run / "runs"),
    }
    stack.up(cfg, env)
    try:
        with open_session(BusSettings(connect=[cfg.endpoint], connect_timeout_ms=5000)) as session:
            yield session
    finally:
        stack.down(cfg)


class Recorder:
    """The live estimates and the truth of every frame set, by seq."""

    def __init__(self, session) -> None:
        self.states: list[JointState] = []
        self.truth: dict[int, np.ndarray] = {}
        self.lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(topics.JOINTS, self._on_joints),
            session.declare_subscriber(topics.SIM_LIVE, self._on_frames),
        ]

    def _on_joints(self, sample) -> None:
        state = codec.decode(sample.payload.to_bytes(), JointState)
        with self.lock:
            self.states.append(state)

    def _on_frames(self, sample) -> None:
        frames = codec.decode(sample.payload.to_bytes(), FrameSet)
        with self.lock:
            self.truth[frames.seq] = np.array(frames.truth.values)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _learned_truth(pairs, q_ref, values) -> np.ndarray:
    """The true joint values (J,) as the learned joints stand for them: relative to the reference, signed."""
    return np.array([sign * (values[j] - q_ref[j]) for _, (j, sign) in sorted(pairs.items())])


def test_live_estimates_follow_the_ground_truth(live, learned):
    _, _, pairs, q_ref = learned
    rec = Recorder(live)
    try:
        assert wait_for(lambda: len(rec.states) >= 30, timeout_s=40), f"{len(rec.states)} estimates"
    finally:
        rec.close()
    with rec.lock:
        scored = [(s, rec.truth[s.seq]) for s in rec.states if s.seq in rec.truth]
    assert len(scored) >= 25
    errors = np.array(
        [np.abs(np.array(s.position, float) - _learned_truth(pairs, q_ref, truth)) for s, truth in scored]
    )
    moved = np.ptp([_learned_truth(pairs, q_ref, t) for _, t in scored], axis=0)
    assert (moved > np.radians(2)).all(), "the trajectory moved both joints while the estimates were scored"
    assert np.isfinite(errors).all()
    assert np.degrees(np.median(errors)) < 0.5, np.degrees(errors)
    seqs = [s.seq for s, _ in scored]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # one estimate per frame set, in order
    latency = [s.latency_ms for s, _ in scored]  # from the frame set's stamp (the first, not followed yet, is slow)
    assert all(s.stamp is not None for s, _ in scored) and min(latency) > 0 and np.median(latency) < 2000, latency


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b'{"positions": {"wrist": 0.1}}', "unknown joint 'wrist'"),
        (b'{"positions": {"elbow": 3.0}}', "outside its range"),
        (b'{"positions": {"shoulder": NaN}}', "invalid JointCommand"),
        (b'{"positions": {"shoulder": null}}', "Expected `float`, got `null`"),
        (b'{"positions": {"shoulder": "0.1"}}', "Expected `float`, got `str`"),
        (b'{"positions": {"shoulder": true}}', "Expected `float`, got `bool`"),
        (b'{"positions": [0.1, 0.2]}', "Expected `object`, got `array`"),
        (b'{"position": {"shoulder": 0.1}}', "unknown field `position`"),
    ],
)
def test_bad_commands_are_refused_on_the_bus_and_move_nothing(live, payload, why):
    link = SimLink(live)
    before = link.command({})  # ends the trajectory: the arm stands
    replies = list(live.get(topics.SIM_COMMAND, payload=payload, timeout=3))
    assert len(replies) == 1 and replies[0].ok is None
    message = replies[0].err.payload.to_string()
    assert message.startswith("command refused") and why in message, message
    after = link.command({})
    assert after.targets == before.targets
    assert all(lo <= q <= hi for q, (lo, hi) in zip(after.positions, after.ranges, strict=True))
    with pytest.raises(ServoError, match="outside its range"):
        link.command({"shoulder": 0.1, "elbow": -3.0})  # a good target beside a bad one: nothing taken
    assert link.command({}).targets == before.targets


def test_servo_on_live_estimates_reaches_the_target(live, learned):
    """The ICINCO loop (Kp = 1, Kd = (1, 0.5)) across the learned range, in the learned coordinates (0 at the
    reference configuration): from 0.8 of each joint's upper learned value to 0.8 of its lower one. (The demo's
    (pi/4, pi/4) -> (-pi/4, -pi/4) goes beyond this short recording's range.)"""
    tmp, _, pairs, q_ref = learned
    ranges = np.array([j["range"] for j in ModelStore(tmp / "model").load().doc["joints"]])
    start = dict(zip(["joint_1", "joint_2"], 0.8 * ranges[:, 1], strict=True))
    goal = dict(zip(["joint_1", "joint_2"], 0.8 * ranges[:, 0], strict=True))
    # estimates may be seconds apart: the follower re-anchors (a cold start) once the arm stands still; and in a
    # fresh checkout the api's first estimates compile numba's kernels (seconds each; twice a clean clone's run
    # lost its estimates for over 10 s here, the same tree's second run passed)
    first = servo(live, ServoConfig(target=start, kp=2.0, kd=0.0, tolerance_rad=0.02, stale_s=30.0))
    assert first.verdict == "converged"
    run = servo(live, ServoConfig(target=goal, kp=1.0, kd=[1.0, 0.5], timeout_s=60.0, stale_s=10.0), first.joint_map)
    assert run.verdict == "converged", run.verdict
    time.sleep(0.3)
    final = _learned_truth(pairs, q_ref, np.array(SimLink(live).command({}).positions))
    target = np.array(list(goal.values()))
    # the loop took the estimate (mapped to the simulator's joints by the probe) to the target there
    np.testing.assert_allclose(run.estimate[-1], run.target, atol=np.radians(0.2))
    errors = np.degrees(np.abs(final - target))
    # The ground truth's error is the estimate's at the end: the followed estimates drift with the motion at 320x240
    # (0.9 deg after 35 deg of elbow motion, services/estimation), so a bound here, and the demo's 640x480 numbers
    # in the README.
    assert (errors < 3.0).all(), errors
    step = np.abs(target - np.array(list(start.values())))
    assert run.settling_s is not None and run.settling_s > 2.0  # a first-order loop of time constants 2 and 1.5 s
    assert (np.abs(run.truth - run.target).max(0) <= step + np.radians(3.0)).all()  # no overshoot past the start
