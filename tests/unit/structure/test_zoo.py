"""Every zoo mechanism learned from the simulator's ground-truth point tracks: points fixed on the visible geoms
of each link (and on the floor around the mechanism) moved with the links' true poses over the simulator's
excitation, 1 mm noise, a few dropouts; no rendering. The learned model must be exactly right: one body per
link, every joint of the right type between the right links (chain or tree), axes within 1 deg (revolute) or
2 deg (prismatic) of the truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from services.sim.ground_truth import GroundTruth, ground_truth_doc
from services.sim.scene import Scene, build_scene, builtin_mjcf, zoo_mjcf, zoo_names
from services.sim.simulator import SimConfig, Simulation
from services.structure import evaluate as ev
from services.structure.learn import LearnConfig, Learned, learn
from shared.tracks import Tracks3D

STATIC_FRAMES = 20
MOVING_FRAMES = 120
NOISE = 0.001  # metres, per coordinate
DROPOUT = 0.03
POINTS_PER_LINK = 50
FLOOR_POINTS = 60
AXIS_LIMIT_DEG = {"revolute": 1.0, "prismatic": 2.0}


@dataclass(frozen=True)
class ZooTracks:
    scene: Scene
    tracks: Tracks3D  # static frames first
    link: np.ndarray  # (N,) index into scene.link_names of each track's true link
    truths: list[ev.JointTruth]  # at the first moving frame (home), values over the moving frames


def _box_surface(centre: np.ndarray, half: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points (n, 3) uniformly on the surface of an axis-aligned box."""
    areas = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    axis = rng.choice(3, n, p=areas / areas.sum())
    p = rng.uniform(-1.0, 1.0, (n, 3))
    p[np.arange(n), axis] = rng.choice([-1.0, 1.0], n)
    return centre + p * half


def _surface_points(scene: Scene, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the world at home on the rendered geoms' box surfaces (``POINTS_PER_LINK`` per moving
    link, split by area), plus floor points around the mechanism; and the MuJoCo body (N,) each is fixed to."""
    m, d = scene.model, scene.data
    scene.set_qpos(scene.home)
    shown = [g for g in range(m.ngeom) if m.geom_group[g] < 3 and m.geom_type[g] != 0 and m.geom_rgba[g, 3] > 0]
    points, bodies = [], []
    for link in scene.link_names:
        geoms = [g for g in shown if scene.links[m.geom_bodyid[g]] == link]
        if not geoms:
            continue
        half = m.geom_aabb[geoms, 3:]
        area = half[:, 0] * half[:, 1] + half[:, 1] * half[:, 2] + half[:, 0] * half[:, 2]
        counts = rng.multinomial(POINTS_PER_LINK, area / area.sum())
        for g, n in zip(geoms, counts, strict=True):
            local = _box_surface(m.geom_aabb[g, :3], m.geom_aabb[g, 3:], int(n), rng)
            points.append(local @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
            bodies.append(np.full(int(n), m.geom_bodyid[g]))
    moving = np.concatenate(points)
    centre, radius = moving[:, :2].mean(0), np.ptp(moving[:, :2], 0).max() / 2 + 0.05
    r, phi = radius * np.sqrt(rng.uniform(0, 1, FLOOR_POINTS)), rng.uniform(0, 2 * np.pi, FLOOR_POINTS)
    floor = np.c_[centre[0] + r * np.cos(phi), centre[1] + r * np.sin(phi), np.zeros(FLOOR_POINTS)]
    return np.concatenate([*points, floor]), np.concatenate([*bodies, np.zeros(FLOOR_POINTS, int)])


def zoo_tracks(name: str, seed: int = 0) -> ZooTracks:
    """Ground-truth tracks (module docstring) of zoo mechanism ``name`` (``"ur5"``: the built-in arm) over the
    multisine excitation that ``obik sim record --mjcf`` plays (its default rig's amplitudes)."""
    rng = np.random.default_rng(seed)
    mjcf = builtin_mjcf() if name == "ur5" else zoo_mjcf(name)
    scene = build_scene(mjcf, None, texture=False, rng=rng)
    config = SimConfig(mjcf=mjcf, frames=MOVING_FRAMES, seed=seed)
    moving = Simulation.prepare(config).qpos
    qpos = np.concatenate([np.repeat(scene.home[None], STATIC_FRAMES, 0), moving])
    X, body = _surface_points(scene, rng)
    poses = GroundTruth(scene, [], qpos).body_poses()  # (T, B, 4, 4)
    T_home = poses[0, body]
    X_body = np.einsum("nji,nj->ni", T_home[:, :3, :3], X - T_home[:, :3, 3])
    pose = poses[:, body]  # (T, N, 4, 4)
    P = np.einsum("tnij,nj->tni", pose[..., :3, :3], X_body) + pose[..., :3, 3]
    P += rng.normal(0.0, NOISE, P.shape)
    visible = rng.random(P.shape[:2]) >= DROPOUT
    visible[STATIC_FRAMES] = True
    link = np.array([scene.link_names.index(scene.links[b]) for b in body])
    truths = ev.truth_from_ground_truth(ground_truth_doc(scene, moving, 30.0))
    return ZooTracks(scene, Tracks3D.create(P.astype(np.float32), visible), link, truths)


@dataclass(frozen=True)
class Verdict:
    bodies: int  # learned
    links: int  # true
    joints: list[dict]  # per true joint: its learned match (type, parent link, axis error) or None
    unconnected: int

    @property
    def exactly_right(self) -> bool:
        return (
            self.bodies == self.links
            and self.unconnected == 0
            and all(j is not None and j["type_ok"] and j["parent_ok"] for j in self.joints)
        )


def verdict(z: ZooTracks, learned: Learned) -> Verdict:
    """The learned structure (the refined model's axes, as ``model.json`` has them) against the truth: bodies
    mapped to links by their tracks' majority."""
    mapping, _ = ev.body_links(learned.labels, z.link, z.scene.link_names)
    k = learned.kinematics
    joints = [
        {"type": j.type, "child": j.child, "axis": k.axes[i], "point": k.points[i], "parent": j.parent}
        for i, j in enumerate(learned.chain.joints)
    ]
    rows = ev.compare_joints(joints, mapping, z.truths, learned.joint_values)
    true_parent = {
        j.name: z.scene.links[z.scene.body_names.index(j.parent_body)] for j in z.scene.joints
    }  # the link each true joint hangs from
    per_truth: dict[str, dict] = {}
    for row, j in zip(rows, joints, strict=True):
        if row["truth"] is None or row["truth"] in per_truth:
            continue
        row["parent_ok"] = mapping.get(j["parent"]) == true_parent[row["truth"]]
        per_truth[row["truth"]] = row
    return Verdict(
        len(learned.bodies),
        len(z.scene.link_names),
        [per_truth.get(t.name) for t in z.truths],
        len(learned.chain.unconnected),
    )


KNOWN_FAILURES = {
    "tree": "seed 1 is exactly right; seed 0 finds one finger and leaves it unconnected (6 bodies for 7 links), "
    "seed 2 clusters the palm's and the fingers' keypoints impurely (6 bodies)",
    "tiny": "seeds 0 and 1 have the right structure, but the 3 cm probe link's axis (pitch2) is 3.7 deg off on seed "
    "0 (1 deg is asked); seed 2 loses the turret's yaw and hangs link1 from the world",
}
SLOW = {"arm7", "ur5"}  # about 7 s and 25 s on the shared 2-core machine


def _cases() -> list:
    cases = []
    for name in [*zoo_names(), "ur5"]:
        marks = [pytest.mark.slow] if name in SLOW else []
        if name in KNOWN_FAILURES:
            marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[name]))
        cases.append(pytest.param(name, marks=marks))
    return cases


@pytest.mark.parametrize("name", _cases())
def test_zoo_mechanism_is_learned_exactly_from_ground_truth_tracks(name):
    z = zoo_tracks(name)
    learned = learn(z.tracks, LearnConfig(), static_frames=STATIC_FRAMES)
    v = verdict(z, learned)
    assert v.bodies == v.links, f"{v.bodies} bodies for {v.links} links"
    for truth, row in zip(z.truths, v.joints, strict=True):
        assert row is not None, f"joint {truth.name} not found"
        assert row["type_ok"], f"joint {truth.name}: learned as the wrong type"
        assert row["parent_ok"], f"joint {truth.name}: hangs from the wrong body"
        assert row["axis_error_deg"] < AXIS_LIMIT_DEG[truth.type], (truth.name, row["axis_error_deg"])
    assert v.exactly_right
