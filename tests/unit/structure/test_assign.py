"""Keypoints given to the bodies they move with, once the chain's model and joint values are known."""

import dataclasses

import numpy as np

from services.structure.assign import reassign
from tests.unit.structure.synthetic import Joint, chain, true_model

JOINTS = [
    Joint("revolute", (0, 0, 1), (0, 0, 0.15), cycles=0.8),
    Joint("revolute", (0, 1, 0), (0, 0, 0.45), amplitude=0.5, cycles=1.9),
]


def test_mislabelled_unassigned_and_foreign_keypoints(rng):
    m = chain(JOINTS, frames=60, noise=0.001)
    model = true_model(m)
    body = model.body.copy()
    X = model.X.copy()
    on2 = np.flatnonzero(m.label == 2)
    wrong, loose = on2[:8], on2[8:14]
    body[wrong] = 1  # clustered with the link before (near the joint they move little)
    body[loose], X[loose] = -1, np.nan  # left unassigned by clustering
    points = m.tracks.points.copy()
    foreign = np.flatnonzero(m.label == 1)[:5]  # points that follow no body: a tracker gone astray
    points[:, foreign] += rng.normal(0, 0.05, (len(points), len(foreign), 3))
    start = dataclasses.replace(model, body=body, X=X)
    got = reassign(start, points, m.tracks.visible, m.values, np.full(len(X), 0.001))
    assert (got.body[wrong] == 2).all() and (got.body[loose] == 2).all()
    assert (got.body[foreign] == -1).all() and np.isnan(got.X[foreign]).all()
    rest = np.setdiff1d(np.arange(len(X)), foreign)
    np.testing.assert_array_equal(got.body[rest], m.label[rest])
    # the coordinates given are where the keypoints sit in the reference configuration
    np.testing.assert_allclose(got.X[loose], m.tracks.points[0, loose], atol=0.003)


def test_keypoints_of_a_body_outside_the_chain_go_to_the_chain_bodies_they_move_with(rng):
    """A body no joint reaches (a loose cluster of several links' points, or an object moving on its own): its
    keypoints that move with a chain body go to it, the others stay on their body."""
    m = chain(JOINTS, frames=60, noise=0.001)
    model = true_model(m)
    body, X = model.body.copy(), model.X.copy()
    mixed = np.r_[np.flatnonzero(m.label == 0)[:6], np.flatnonzero(m.label == 2)[:4]]
    loner = np.flatnonzero(m.label == 1)[:5]  # these follow no chain body: an object of its own
    body[mixed], body[loner] = 3, 3
    points = m.tracks.points.copy()
    points[:, loner] += np.linspace(0.0, 0.3, len(points))[:, None, None] * np.array([1.0, 0.0, 0.0])
    got = reassign(
        dataclasses.replace(model, body=body, X=X), points, m.tracks.visible, m.values, np.full(len(X), 0.001)
    )
    np.testing.assert_array_equal(got.body[mixed], m.label[mixed])
    assert (got.body[loner] == 3).all()
    np.testing.assert_array_equal(got.X[loner], X[loner])


def test_a_body_that_duplicates_a_larger_one_gives_it_its_keypoints(monkeypatch):
    """A few points of link 1 clustered apart and were chained to the base by a joint of their own, about nearly
    the same axis as link 1's: they move with link 1 as well as with their own body (whose joint, fitted to them,
    fits them a little better). They go to link 1; the other keypoints stay where they are."""
    m = chain(JOINTS, frames=80, noise=0.001)
    model = true_model(m)
    split = np.flatnonzero(m.label == 1)[:12]
    body = model.body.copy()
    body[split] = 3
    axis = np.array([0.002, 0.0, 1.0])
    twin = dataclasses.replace(
        model,
        body=body,
        joint_types=[*model.joint_types, "revolute"],
        parents=[*model.parents, 0],
        children=[*model.children, 3],
        axes=np.r_[model.axes, [axis / np.linalg.norm(axis)]],
        points=np.r_[model.points, [[0.0005, 0.0, 0.15]]],
    )
    values = np.c_[m.values, m.values[:, 0]]
    R, t = twin.poses(values)[3]
    points = m.tracks.points.copy()
    noise = points[:, split] - m.tracks.points[0, split] @ np.swapaxes(m.poses[1][:, :3, :3], 1, 2)
    points[:, split] = twin.X[split] @ np.swapaxes(R, 1, 2) + t[:, None] + noise - m.poses[1][:, None, :3, 3]
    sigma = np.full(len(body), 0.001)
    got = reassign(twin, points, m.tracks.visible, values, sigma)
    np.testing.assert_array_equal(got.body, m.label)
    monkeypatch.setattr("services.structure.assign.TIE", 0.0)  # no ties: each keypoint where it scatters least
    assert (reassign(twin, points, m.tracks.visible, values, sigma).body[split] == 3).mean() > 0.8
