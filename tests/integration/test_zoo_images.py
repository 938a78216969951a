"""From images to the structure of zoo mechanisms, rendered in the default rig, tracked with klt and learned, as
``bench.zoo`` runs them: the gantry crane (a bridge on two rails, a trolley on the bridge, a hoist: prismatic
joints; a rotating 2.4 cm tool on the hoist, learned or said to be unseen), and the tree, a four-joint arm whose
palm carries two fingers of 8 mm on slides: too thin for the keypoints of bodies of their own (the README's zoo
table says so), which the depth check says on some recordings and not on others."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.zoo import learning_simulation, track_links
from bench.zoo_verdict import axis_errors, body_links, value_errors
from services.sim.ground_truth import GroundTruth
from services.sim.recorder import record
from services.sim.scene import zoo_mjcf
from services.structure import evaluate as ev
from services.structure.cli import depth_views
from services.structure.depth_check import checked
from services.structure.learn import LearnConfig, learn
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STATIC, MOVING = 40, 150
PRISMATIC = [("bridge_x", "world", "bridge"), ("trolley_y", "bridge", "trolley"), ("hoist_z", "trolley", "hoist")]
TOOL = ("hoist", "tool")  # the 2.4 cm tool turning on the hoist


def _learned(name: str, seed: int, tmp_path):
    """A zoo mechanism's learning run recorded, tracked, learned and checked against its depth images."""
    root = record(learning_simulation(zoo_mjcf(name), seed, MOVING, STATIC, 640, 480), tmp_path / "learn")
    dataset, ref = Dataset.open(root), STATIC - 1
    tracks = track_dataset(dataset, TrackConfig(ref_frame=ref))
    learned = learn(tracks, LearnConfig(), cameras=list(dataset.cameras), static_frames=ref)
    motion = tracks.select_frames(range(ref, tracks.frames))
    learned = checked(learned, motion, depth_views(dataset, range(ref, tracks.frames), motion.frames))
    true_link, link_names = track_links(root, tracks, ref)
    return root, ref, learned, body_links(learned.labels, true_link, link_names)


def _said_near(learned, root, ref: int, links: tuple[str, ...]) -> list[str]:
    """The unseen surfaces the depth check said on or within 2 cm of one of ``links`` (in frame ``ref``): nearer
    its frame than its geoms reach from it."""
    gt = GroundTruth.load(root)
    model, poses = gt.scene.model, gt.body_poses()[ref]
    ids = [model.body(name).id for name in links]
    at = np.array([poses[b][:3, 3] for b in ids])
    reach = np.array(
        [
            max(
                np.linalg.norm(model.geom_pos[g]) + model.geom_rbound[g] for g in np.flatnonzero(model.geom_bodyid == b)
            )
            for b in ids
        ]
    )
    said = []
    for d in learned.diagnostics:
        if d.kind == "unseen_surface":
            centre = np.array([d.evidence[k] for k in ("x_m", "y_m", "z_m")])
            if (np.linalg.norm(at - centre, axis=1) < reach + 0.02).any():
                said.append(d.text())
    return said


def test_the_gantrys_chain_is_learned_from_images_and_its_tool_learned_or_said(tmp_path):
    root, ref, learned, links = _learned("gantry", 1, tmp_path)

    found = _joints(learned, links)
    for _, parent, child in PRISMATIC:  # one body per link, joined by a prismatic joint, in the true chain
        assert found.get((parent, child)) == "prismatic", (parent, child, found)
    # the tool: learned on its revolute joint (the second look found it on the recordings the zoo table was made
    # with), or, where its tracks are lost in its swing and it merges into the hoist (this seed on others), said
    tool = found.get(TOOL) == "revolute"
    assert tool or _said_near(learned, root, ref, ("tool",)), (found, [d.text() for d in learned.diagnostics])
    # and nothing else: the still frame and rails are one base (tracks dragged along a rail by the bridge's feet
    # once made more), every body is in the chain
    assert len(learned.bodies) == len(PRISMATIC) + 1 + tool and not learned.chain.unconnected, found

    doc = json.loads((root / "ground_truth.json").read_text())
    truths = [t for t in ev.truth_from_ground_truth(doc, frames=range(ref, len(doc["qpos"]))) if t.type == "prismatic"]
    model_doc = {
        "joints": [
            {"type": t, "child": c, "axis": a}
            for t, c, a in zip(
                learned.kinematics.joint_types, learned.kinematics.children, learned.kinematics.axes, strict=True
            )
        ]
    }
    axes = axis_errors(model_doc, links, truths)
    assert {name for name, _, _ in PRISMATIC} <= set(axes)
    assert max(axes[name] for name, _, _ in PRISMATIC) < 2.0, axes
    errors = value_errors(model_doc, links, truths, learned.joint_values)  # mm, over the learning frames
    for name, _, _ in PRISMATIC:
        assert np.nanmedian(errors[name]) < 2.0 and np.isfinite(errors[name]).mean() > 0.9, (name, errors[name])


TREE_ARM = [
    ("yaw", "world", "turret"),
    ("shoulder", "turret", "upper_arm"),
    ("elbow", "upper_arm", "forearm"),
    ("wrist", "forearm", "palm"),
]
FINGERS = ("finger_left", "finger_right")


def _joints(learned, links: dict[int, str]) -> dict[tuple[str | None, str | None], str]:
    k = learned.kinematics
    return {(links.get(p), links.get(c)): t for p, c, t in zip(k.parents, k.children, k.joint_types, strict=True)}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return _learned("tree", 1, tmp_path_factory.mktemp("tree"))


def test_the_trees_arm_is_learned_and_its_fingers_are_no_bodies(tree):
    _, _, learned, links = tree
    found = _joints(learned, links)
    for _, parent, child in TREE_ARM:
        assert found.get((parent, child)) == "revolute", (parent, child, found)
    assert not set(FINGERS) & set(links.values()), links  # not learned: their few tracks make no body


@pytest.mark.xfail(
    reason="since the generated dots show in grey the depth check says the fingers in seeds 1-5 (README, 'The "
    "generated textures' dots in grey'); before, one machine's seed 1 left them unsaid (they slide 5.5 mm RMS "
    "where the check asks 1.5 cm of see-through), and renders differ a little from machine to machine",
    strict=False,
)
def test_the_trees_fingers_are_said_to_be_unseen(tree):
    root, ref, learned, _ = tree
    said = _said_near(learned, root, ref, FINGERS)
    assert said, [d.text() for d in learned.diagnostics]
    assert len(said) == sum(d.kind == "unseen_surface" for d in learned.diagnostics)  # none said elsewhere
