"""Refinement of a chain model over all frames: tilted axes, shifted axis points and a body's keypoints set off
by a small rigid motion (what pairwise joint fits and per-body reference coordinates leave) are all corrected."""

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from services.structure.estimator import estimate_frames
from services.structure.refine import refine
from shared.geometry import angle_between
from tests.unit.structure.synthetic import Joint, chain, true_model

JOINTS = [
    Joint("revolute", (0, 0, 1), (0, 0, 0.15), cycles=0.8),
    Joint("prismatic", (1, 0, 0), amplitude=0.1, cycles=1.1),
    Joint("revolute", (0, 1, 0), (0, 0, 0.75), amplitude=0.5, cycles=1.9),
]


def _tilted(a, degrees, rng):
    across = np.cross(a, rng.normal(size=3))
    return Rotation.from_rotvec(np.deg2rad(degrees) * across / np.linalg.norm(across)).apply(a)


def test_refinement_recovers_the_chain_model(rng):
    m = chain(JOINTS, frames=60, noise=0.001, points_per_body=60)
    truth = true_model(m)
    X = truth.X.copy()
    on = truth.body == 2  # the reference coordinates of one body off by 0.5 deg and 1 mm
    c = X[on].mean(0)
    X[on] = Rotation.from_rotvec([0.0, np.deg2rad(0.5), 0.0]).apply(X[on] - c) + c + [0.001, 0.0, 0.0]
    start = dataclasses.replace(
        truth,
        X=X,
        axes=np.array([_tilted(a, 1.5, rng) for a in truth.axes]),
        points=truth.points + np.array([[0.004, -0.003, 0.0], [0.0, 0.0, 0.0], [-0.003, 0.0, 0.002]]),
    )
    values = estimate_frames(start, m.tracks.points, m.tracks.visible, sequence=True).positions
    before = np.abs(values - m.values)
    model = refine(start, m.tracks.points, m.tracks.visible, values, scale=0.003).model
    refined = estimate_frames(model, m.tracks.points, m.tracks.visible, values, sequence=True).positions
    for a, b in zip(model.axes, truth.axes, strict=True):
        assert np.degrees(angle_between(a, b, undirected=True)) < 0.1
    for j in (0, 2):  # the revolute axes pass through their points again
        d = model.points[j] - truth.points[j]
        assert np.linalg.norm(d - np.dot(d, truth.axes[j]) * truth.axes[j]) < 0.001
    after = np.abs(refined - m.values)
    assert np.degrees(after[0, [0, 2]]).max() < 0.05 and after[0, 1] < 0.0003  # frame 0 stays the zero
    floor = np.abs(estimate_frames(truth, m.tracks.points, m.tracks.visible).positions - m.values)  # the true model's
    for cols in ([0, 2], [1]):  # the reference frame, with its noise, sets the zeros: a little above the floor
        assert np.median(after[:, cols]) < 1.3 * np.median(floor[:, cols]) < 0.65 * np.median(before[:, cols])


def test_a_keypoint_set_turned_about_its_own_axis_gets_its_zero_back():
    """A body's keypoints turned about its own joint's axis, with that joint's values shifted to match in every
    frame but the reference, fit all other frames exactly: only the reference frame says where the joint's zero
    is (the refinement does not turn a keypoint set about its own axis: under the robust loss that turn drifted a
    wrist's zero by 20 deg). The refined model counts every frame's value from there."""
    m = chain(JOINTS, frames=60, noise=0.001, points_per_body=60)
    truth = true_model(m)
    turn = np.deg2rad(6.0)
    on = truth.body == 3
    c = truth.points[2]
    X = truth.X.copy()
    X[on] = Rotation.from_rotvec(turn * truth.axes[2]).apply(X[on] - c) + c
    start = dataclasses.replace(truth, X=X)
    values = m.values.copy()
    values[1:, 2] -= turn  # the turned keypoints seen where they are: each frame's value off by the turn
    refined = refine(start, m.tracks.points, m.tracks.visible, values, scale=0.003)
    floor = np.abs(estimate_frames(truth, m.tracks.points, m.tracks.visible).positions[:, 2] - m.values[:, 2])
    error = np.abs(refined.values[:, 2] - m.values[refined.frames, 2])
    assert error[0] == 0 and np.median(error) < 1.5 * np.median(floor) and error.max() < 1.5 * floor.max()
    again = estimate_frames(refined.model, m.tracks.points, m.tracks.visible, refined.values, sequence=True)
    assert np.median(np.abs(again.positions[:, 2] - m.values[:, 2])) < 1.3 * np.median(floor)
