"""Which end bodies learning treats as unsure: small, with no child, and a joint that either barely moves them or
fits their motion only beyond the noise."""

import dataclasses

import numpy as np
import pytest

from services.structure import diagnostics as dg
from services.structure.joints import JointFit


def _fit(
    parent: int, child: int, rigid_mm: float, joint_mm: float, limit_mm: float, point=(0.3, 0.0, 0.0), axis=(0, 0, 1)
) -> JointFit:
    """A revolute joint fit; by default each child's axis is parallel to its parent's, 0.3 m from it."""
    nan3 = np.full(3, np.nan)
    residuals = {"rigid": rigid_mm / 1000, "revolute": joint_mm / 1000, "prismatic": 2 * joint_mm / 1000}
    return JointFit(
        parent, child, "revolute", np.array(axis, float), np.array(point) * child, np.zeros(10), joint_mm / 1000,
        limit_mm / 3000, residuals, nan3, nan3, 1, 2, nan3, limit_mm / 1000,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("rigid_mm", "joint_mm", "keypoints", "unsure"),
    [
        (80.0, 1.0, 15, False),  # well excited, fitted within the noise
        (8.0, 1.0, 15, True),  # moved under 3 times the 3 mm rigid limit: weakly excited
        (80.0, 5.8, 15, True),  # fitted only beyond the 3 mm limit (explains most of the motion, not within noise)
        (80.0, 5.8, 60, False),  # the same joint on a body of 60 keypoints: kept
    ],
)
def test_an_end_body_is_unsure_when_small_and_its_joint_weak_or_misfit(rigid_mm, joint_mm, keypoints, unsure):
    joints = [_fit(0, 1, 100.0, 1.0, 3.0), _fit(1, 2, rigid_mm, joint_mm, 3.0)]
    counts = np.array([500, 200, keypoints])
    assert dg.unsure_leaves(joints, counts, 30, {}) == ([2] if unsure else [])


def test_a_body_with_a_child_is_never_unsure():
    joints = [_fit(0, 1, 8.0, 5.8, 3.0), _fit(1, 2, 80.0, 1.0, 3.0)]
    assert dg.unsure_leaves(joints, np.array([500, 10, 200]), 30, {}) == []


@pytest.mark.parametrize(
    ("point", "axis", "unsure"),
    [
        ((0.0, 0.0, 0.05), (0.0, 0.05, 1.0), True),  # about its parent's axis (0.05 m along it, 2.9 deg off)
        ((0.0, 0.02, 0.0), (0.0, 0.0, 1.0), False),  # parallel, 2 cm away
        ((0.0, 0.0, 0.05), (0.0, 0.2, 1.0), False),  # through it, 11 deg off
    ],
)
def test_a_small_end_body_turning_about_its_parents_own_axis_is_unsure(point, axis, unsure):
    """A well excited, well fitted end joint on the axis of its parent's joint: its points lie about that joint."""
    joints = [_fit(0, 1, 100.0, 1.0, 3.0), _fit(1, 2, 80.0, 1.0, 3.0, point=point, axis=axis)]
    joints[1] = dataclasses.replace(joints[1], point=np.array(point) + joints[0].point)
    assert dg.unsure_leaves(joints, np.array([500, 200, 15]), 30, {}) == ([2] if unsure else [])


@pytest.mark.parametrize(
    ("turned", "elsewhere_mm", "unsure"),
    [
        (0.28, 12.0, False),  # turned far, moving twice as much against the base: a small link turned far
        (0.28, 7.0, True),  # moving about as much against the base: possibly a part of it
        (0.1, 12.0, True),  # turned little: weakly excited
    ],
)
def test_a_weakly_moved_end_body_turned_far_is_sure(turned, elsewhere_mm, unsure):
    """The zoo's gantry tool (seed 2): a 2.4 cm bar, 17 keypoints, turned by 0.28 rad RMS, moving 6.2 mm RMS on
    its joint against a 3.8 mm rigid limit and twice that against the next body."""
    t = np.linspace(0, 4 * np.pi, 40)
    leaf = dataclasses.replace(_fit(1, 2, 6.2, 1.0, 3.8), values=turned * np.sqrt(2) * np.sin(t))
    joints = [_fit(0, 1, 100.0, 1.0, 3.0), leaf]
    fits = {(1, 2): leaf, (0, 2): _fit(0, 2, elsewhere_mm, 5.0, 3.8)}
    assert dg.unsure_leaves(joints, np.array([500, 200, 17]), 30, fits) == ([2] if unsure else [])


def test_messages_name_bodies_as_the_model_numbers_them():
    """The learner's body ids are not the model's (the base becomes 0): a message names the model's."""
    d = dg.Diagnostic("no_single_joint", (3, 1), "body {0} moves against body {1}: no single joint fits")
    assert d.doc({3: 2, 1: 0})["message"] == "body 2 moves against body 0: no single joint fits"
    assert d.doc({3: 2, 1: 0})["bodies"] == [2, 0] and d.text() == "body 3 moves against body 1: no single joint fits"


def _moving(R: np.ndarray, t: np.ndarray, X: np.ndarray):
    from services.structure.joints import Body
    from services.structure.rigid import BodyPoses

    T = len(R)
    return Body(X, BodyPoses(R, t, np.ones(T, bool), np.full(T, 5e-4), np.ones((T, len(X)), bool)))


def _rotations(axes: list[np.ndarray], angles: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    out = np.broadcast_to(np.eye(3), (len(angles), 3, 3)).copy()
    for a, q in zip(axes, angles.T, strict=True):
        out = out @ Rotation.from_rotvec(np.outer(q, a)).as_matrix()
    return out


@pytest.mark.parametrize(
    ("joints", "rotational", "translational", "pivot"),
    [  # two hinges through one point 0.5 m from the origin, turned 0.6 rad: their composition spans 3 rotations
        ("universal", 3, 0, True),
        ("planar", 1, 2, False),  # dm_control's walker: two slides and a hinge from the world
    ],
)
def test_a_body_moving_with_more_than_one_joint_says_how_it_moves(joints, rotational, translational, pivot):
    from services.structure.joints import analyse_pair

    T, rng = 60, np.random.default_rng(0)
    angles = np.stack([np.sin(np.linspace(0, 5, T)), np.sin(np.linspace(0, 7, T) + 1)], 1) * 0.6
    X = rng.normal([0.3, 0.1, 0.6], 0.05, (40, 3))
    if joints == "universal":
        R, c = _rotations([np.array([1.0, 0, 0]), np.array([0, 1.0, 0])], angles), np.array([0.3, 0.1, 0.5])
        t = c - R @ c
    else:
        R = _rotations([np.array([0, 1.0, 0])], angles[:, :1])
        t = np.stack([0.2 * angles[:, 1], np.zeros(T), 0.1 * np.cos(np.linspace(0, 3, T)) - 0.1], 1)
    still = _moving(np.broadcast_to(np.eye(3), (T, 3, 3)).copy(), np.zeros((T, 3)), rng.normal(0, 0.2, (40, 3)))
    fit = analyse_pair(0, 1, still, _moving(R, t, X), T)
    assert fit.type == "none"
    (said,) = dg.unexplained([1], {(0, 1): fit})
    assert f"with {rotational} rotational" in said.text() and f"and {translational} translational" in said.text()
    assert ("about a fixed point" in said.text()) == pivot
    assert said.evidence["translation_dof_about_pivot"] == translational
