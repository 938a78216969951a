"""bench.zoo's verdict on a learned model against the simulator's truth: what it names wrong."""

import numpy as np

from bench.zoo_verdict import TrueJoint, problems

LINKS = ["world", "arm", "hand"]
TRUTH = [TrueJoint("j1", "revolute", "world", "arm"), TrueJoint("j2", "revolute", "arm", "hand")]


def _doc(joints: list[tuple[int, int]], bodies: int) -> dict:
    return {
        "bodies": [{"id": b} for b in range(bodies)],
        "joints": [
            {"name": f"joint_{k}", "type": "revolute", "parent": p, "child": c} for k, (p, c) in enumerate(joints)
        ],
        "unconnected_bodies": [],
    }


def test_the_right_model_has_no_problem():
    labels = np.array([0, 0, 1, 1, 2, 2])
    assert problems(_doc([(0, 1), (1, 2)], 3), labels, labels, LINKS, TRUTH) == []


def test_a_link_split_in_two_bodies_names_the_joint_between_them():
    """The SCARA's seed 9: a link posed as two bodies that the chain joins by a joint of its own."""
    labels, true_link = np.array([0, 0, 1, 3, 2, 2]), np.array([0, 0, 1, 1, 2, 2])
    found = problems(_doc([(0, 1), (1, 3), (3, 2)], 4), labels, true_link, LINKS, TRUTH)
    assert "link arm split into bodies [1, 3]" in found
    assert "extra revolute joint joint_1 within arm (bodies 1, 3)" in found
    assert not any(p.startswith("joint j") for p in found)  # both true joints found, between the right links
