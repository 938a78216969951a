"""From images to the structure of zoo mechanisms, rendered in the default rig, tracked with klt and learned, as
``bench.zoo`` runs them: the gantry crane (a bridge on two rails, a trolley on the bridge, a hoist: prismatic
joints; a rotating tool on the hoist), and the tree, a four-joint arm whose palm carries two fingers of 8 mm on
slides: too thin for the keypoints of bodies of their own (the README's zoo table says so), which the depth check
says."""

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
TOOL = ("hoist", "tool")  # the 2.4 cm tool turning on the hoist: found by learning's second look


def test_the_gantrys_chain_is_learned_from_images(tmp_path):
    root = record(learning_simulation(zoo_mjcf("gantry"), 1, MOVING, STATIC, 640, 480), tmp_path / "learn")
    dataset, ref = Dataset.open(root), STATIC - 1
    tracks = track_dataset(dataset, TrackConfig(ref_frame=ref))
    learned = learn(tracks, LearnConfig(), cameras=list(dataset.cameras), static_frames=ref)

    true_link, link_names = track_links(root, tracks, ref)
    links = body_links(learned.labels, true_link, link_names)
    found = {
        (links.get(p), links.get(c)): t
        for p, c, t in zip(
            learned.kinematics.parents, learned.kinematics.children, learned.kinematics.joint_types, strict=True
        )
    }
    for _, parent, child in PRISMATIC:  # one body per link, joined by a prismatic joint, in the true chain
        assert found.get((parent, child)) == "prismatic", (parent, child, found)
    assert found.get(TOOL) == "revolute", found
    # and nothing else: the still frame and rails are one base (tracks dragged along a rail by the bridge's feet
    # once made more), every body is in the chain
    assert len(learned.bodies) == len(PRISMATIC) + 2 and not learned.chain.unconnected, found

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


def test_the_trees_arm_is_learned_and_its_fingers_said_to_be_unseen(tmp_path):
    root = record(learning_simulation(zoo_mjcf("tree"), 1, MOVING, STATIC, 640, 480), tmp_path / "learn")
    dataset, ref = Dataset.open(root), STATIC - 1
    tracks = track_dataset(dataset, TrackConfig(ref_frame=ref))
    learned = learn(tracks, LearnConfig(), cameras=list(dataset.cameras), static_frames=ref)
    motion = tracks.select_frames(range(ref, tracks.frames))
    learned = checked(learned, motion, depth_views(dataset, range(ref, tracks.frames), motion.frames))

    true_link, link_names = track_links(root, tracks, ref)
    links = body_links(learned.labels, true_link, link_names)
    found = _joints(learned, links)
    for _, parent, child in TREE_ARM:
        assert found.get((parent, child)) == "revolute", (parent, child, found)
    assert not set(FINGERS) & set(links.values()), links  # not learned: their few tracks make no body

    gt = GroundTruth.load(root)
    poses = gt.body_poses()[ref]
    fingers = np.array([poses[gt.scene.model.body(f).id][:3, 3] for f in FINGERS])
    unseen = [d for d in learned.diagnostics if d.kind == "unseen_surface"]
    assert unseen, [d.text() for d in learned.diagnostics]
    for d in unseen:  # each said where a finger is (the fingers' frames sit at the palm, 2-4 cm from their middle)
        centre = np.array([d.evidence[k] for k in ("x_m", "y_m", "z_m")])
        assert np.min(np.linalg.norm(fingers - centre, axis=1)) < 0.06, (d.text(), fingers)
