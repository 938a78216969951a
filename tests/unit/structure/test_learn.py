"""Learning on synthetic mechanisms with known answers."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.structure.estimator import estimate
from services.structure.learn import LearnConfig, LearnError, learn
from services.structure.model import build_model
from shared.geometry import angle_between
from shared.tracks import Tracks3D
from tests.unit.structure.synthetic import Joint, chain


def _assert_bodies_match(learned, truth_labels):
    for b in range(len(learned.bodies)):
        members = truth_labels[learned.labels == b]
        assert len(members) and np.bincount(members).max() / len(members) > 0.95
    assert (learned.labels >= 0).mean() > 0.9


def _values_error(learned_values, truth):
    sign = 1.0 if np.nansum(learned_values * truth) >= 0 else -1.0
    return np.nanmax(np.abs(sign * learned_values - truth))


def test_two_bodies_one_revolute_joint():
    m = chain([Joint("revolute", (0, 1, 0), (0, 0, 0.15))], noise=0.001)
    L = learn(m.tracks)
    assert len(L.bodies) == 2
    _assert_bodies_match(L, m.label)
    (j,) = L.chain.joints
    assert j.type == "revolute"
    assert np.degrees(angle_between(j.axis, (0, 1, 0), undirected=True)) < 0.5
    d = j.point - np.array([0, 0, 0.15])
    assert np.linalg.norm(d - np.dot(d, (0, 1, 0)) * np.array([0, 1, 0])) < 0.003
    assert np.degrees(_values_error(j.values, m.values[:, 0])) < 0.5


def test_three_links_in_chain_order_with_parallel_axes():
    joints = [
        Joint("revolute", (0, 0, 1), (0, 0, 0.15), cycles=0.8),
        Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.3),
        Joint("revolute", (0, 1, 0), (0, 0, 0.75), amplitude=0.5, cycles=1.9),
    ]
    m = chain(joints, frames=100)
    L = learn(m.tracks)
    assert len(L.bodies) == 4
    _assert_bodies_match(L, m.label)
    truth_of = {b: int(np.bincount(m.label[L.labels == b]).argmax()) for b in range(4)}
    assert [truth_of[b] for b in L.chain.order] == [0, 1, 2, 3]
    for j, truth in zip(L.chain.joints, joints, strict=True):
        assert j.type == "revolute"
        assert np.degrees(angle_between(j.axis, truth.axis, undirected=True)) < 0.5


@pytest.mark.parametrize("noise", [0.0005, 0.002, 0.004])
def test_revolute_and_prismatic_joints_are_told_apart_under_noise(noise):
    joints = [Joint("prismatic", (1, 0, 0), amplitude=0.2), Joint("revolute", (0, 0, 1), (0.0, 0.0, 0.45), cycles=1.4)]
    m = chain(joints, noise=noise, frames=100, points_per_body=50)
    L = learn(m.tracks)
    assert [j.type for j in L.chain.joints] == ["prismatic", "revolute"]
    assert np.degrees(angle_between(L.chain.joints[0].axis, (1, 0, 0), undirected=True)) < 1.0
    v = L.chain.joints[0].values
    sign = 1.0 if np.nansum(v * m.values[:, 0]) >= 0 else -1.0
    err = np.abs(sign * v - m.values[:, 0])
    assert np.median(err) < max(noise, 0.001) and err.max() < max(5 * noise, 0.002)


def test_estimation_recovers_joint_values_with_missing_keypoints(rng):
    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, frames=80)
    L = learn(m.tracks)
    k = 37
    Y = m.tracks.points[k].astype(float)
    seen = m.tracks.visible[k] & (rng.random(len(Y)) > 0.4)
    est = estimate(L.kinematics, Y, seen)
    for i in range(2):
        sign = 1.0 if np.nansum(L.chain.joints[i].values * m.values[:, i]) >= 0 else -1.0
        assert abs(sign * est.positions[i] - m.values[k, i]) < np.deg2rad(0.3)
    assert est.residual_mm < 3.0
    # hide the last body: its joint is not observable, the first one still is
    last = L.chain.order[-1]
    est = estimate(L.kinematics, Y, seen & (L.kinematics.body != last))
    assert last in est.bodies_missing
    assert np.isnan(est.positions[1]) and np.isfinite(est.positions[0])


def test_no_motion_is_an_error():
    m = chain([Joint("revolute", (0, 0, 1), amplitude=0.0)])
    with pytest.raises(LearnError, match="no relative motion"):
        learn(m.tracks)


def test_too_few_frames_is_an_error():
    m = chain([Joint("revolute", (0, 0, 1))], frames=6)
    with pytest.raises(LearnError, match="too few frames"):
        learn(m.tracks)


def test_complete_linkage_is_selectable():
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))], noise=0.0005)
    L = learn(m.tracks, LearnConfig(clustering="complete"))
    assert L.clustering.method == "complete" and len(L.bodies) >= 2


def test_nan_points_are_treated_as_missing():
    m = chain([Joint("revolute", (0, 1, 0), (0, 0, 0.15))])
    pts = m.tracks.points.copy()
    pts[5:9, :10] = np.nan
    tracks = Tracks3D.create(pts, np.ones(m.tracks.visible.shape, bool))
    assert not tracks.visible[5:9, :10].any()
    assert learn(tracks).chain.joints[0].type == "revolute"


def test_a_body_emptied_by_reassignment_is_dropped_and_the_chain_learned_again(monkeypatch):
    """When reassignment leaves a chain body with fewer than ``min_body`` keypoints (its tracks move with other
    bodies: a cluster split off by noise), learning runs again without it instead of keeping an empty body."""
    import services.structure.learn as learn_module

    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, frames=80)
    real, calls = learn_module.reassign, []

    def emptying(model, *args, **kwargs):  # the first reassignment takes every keypoint off the last body
        got = real(model, *args, **kwargs)
        calls.append(model.children[-1])
        if len(calls) == 1:
            got = dataclasses.replace(got, body=np.where(got.body == model.children[-1], -1, got.body))
        return got

    monkeypatch.setattr(learn_module, "reassign", emptying)
    L = learn(m.tracks, LearnConfig(second_look=False))  # the second look would find the emptied body again
    assert len(calls) == 2 and len(L.bodies) == 2 and len(L.chain.joints) == 1
    on_last = m.label == 2
    assert (L.labels[on_last] == -1).mean() > 0.9  # the emptied body's tracks fit neither remaining body
    assert np.degrees(angle_between(L.chain.joints[0].axis, (0, 0, 1), undirected=True)) < 0.5


def test_learning_again_poses_the_bodies_kept_as_learned(monkeypatch):
    """The bodies a model learned are posed whole when learning again without a dropped one: split again, a body
    can leave a part that reassignment empties, and the model ends with an empty body (the zoo's gantry, seed 4:
    a bridge body of 134 bridge and 12 rail points split again into two bodies, one of them left without a
    keypoint, and the second look's model was refused for it)."""
    import services.structure.learn as learn_module

    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, frames=80)
    real_reassign, real_split, divided = learn_module.reassign, learn_module.split, []

    def emptying(model, *args, **kwargs):  # the first reassignment takes every keypoint off the last body
        got = real_reassign(model, *args, **kwargs)
        if False not in divided:
            got = dataclasses.replace(got, body=np.where(got.body == model.children[-1], -1, got.body))
        return got

    def splitting(*args):  # each cluster's split: whether it may divide
        divided.append(args[-1])
        return real_split(*args)

    monkeypatch.setattr(learn_module, "reassign", emptying)
    monkeypatch.setattr(learn_module, "split", splitting)
    L = learn(m.tracks, LearnConfig(second_look=False))
    assert divided == [True] * 3 + [False] * 2  # the first clusters split where they hold two parts; then not
    assert len(L.bodies) == 2 and len(L.chain.joints) == 1
    assert all(len(np.unique(m.label[L.labels == b])) == 1 for b in range(2))  # each body one link's points


def test_a_thin_body_that_holds_the_chain_together_is_kept(monkeypatch):
    """Reassignment after a poorly fitted first chain can leave a middle link with few keypoints (the zoo's
    arm7, seed 2: link 3 kept 12 of 119). Learned again without it, the links beyond it move against the one
    before it with two joints' motion, and the chain stops there; the first model, whose chain reaches every
    body, is kept."""
    import services.structure.learn as learn_module

    joints = [
        Joint("revolute", (0, 0, 1), (0, 0, 0.15)),
        Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5),
        Joint("revolute", (1, 0, 0), (0, 0, 0.75), cycles=0.7),
    ]
    m = chain(joints, frames=80)
    real, calls = learn_module.reassign, []

    def thinning(model, *args, **kwargs):  # the first reassignment takes all but 4 keypoints off link 2
        got = real(model, *args, **kwargs)
        calls.append(len(calls))
        if len(calls) == 1:
            middle = model.children[1]
            on = np.flatnonzero(got.body == middle)
            got = dataclasses.replace(got, body=np.where(np.isin(np.arange(len(got.body)), on[4:]), -1, got.body))
        return got

    monkeypatch.setattr(learn_module, "reassign", thinning)
    L = learn(m.tracks, LearnConfig(second_look=False))  # the rounds alone: the second look clusters what was taken off
    assert len(calls) == 2  # learned again once, and that model not taken
    assert len(L.bodies) == 4 and len(L.chain.joints) == 3 and not L.chain.unconnected
    assert not [d for d in L.diagnostics if d.kind == "dropped"]


def test_a_body_no_single_joint_reaches_is_reported_with_its_evidence():
    """The middle link of three unseen (no keypoints): the last moves against the base with two joints' motion.
    No single joint fits, and the model says which body, against which, and why (bodies as the model numbers
    them)."""
    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, frames=80)
    keep = np.flatnonzero(m.label != 1)
    tracks = Tracks3D.create(m.tracks.points[:, keep], m.tracks.visible[:, keep])
    learned = learn(tracks)
    doc = build_model(learned, tracks, []).doc
    assert len(learned.bodies) == 2 and not doc["joints"] and len(doc["unconnected_bodies"]) == 1
    (reported,) = [d for d in doc["diagnostics"] if d["kind"] == "no_single_joint"]
    e = reported["evidence"]
    assert reported["bodies"] == [doc["unconnected_bodies"][0], doc["chain"][0]] and e["parent"] == doc["chain"][0]
    assert e["rotation_dof"] >= 2 and "no single joint fits" in reported["message"]
    child, parent = reported["bodies"]  # the message names the bodies as the model numbers them
    assert reported["message"].startswith(f"body {child} moves against body {parent} with ")
    best = min(e["revolute_residual_mm"], e["prismatic_residual_mm"])
    assert best > e["limit_mm"] and best > 0.3 * e["rigid_residual_mm"]  # no joint model explains the motion


def test_a_relearn_that_leaves_nothing_moving_keeps_the_first_model(monkeypatch):
    """Left out as thin or unsure, the only moving body takes all motion with it (the zoo's tree, seed 2, with
    its noise floor lowered): learning again would find every body still. The first model stands."""
    import services.structure.learn as learn_module

    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))], frames=60)
    monkeypatch.setattr(learn_module.dg, "unsure_leaves", lambda joints, counts, least, fits: [j.child for j in joints])
    L = learn(m.tracks)
    assert len(L.bodies) == 2 and len(L.chain.joints) == 1
    _assert_bodies_match(L, m.label)


@pytest.mark.parametrize(("amplitude", "kept"), [(0.08, False), (0.3, True)])
def test_a_small_end_body_on_a_weakly_excited_joint_is_dropped_saying_why(amplitude, kept):
    """A 15-keypoint body ending the chain: turned by 0.08 rad its joint moves it under 3 times the motion noise
    gives, too little to tell a joint from noise or from a mix of two links' points (the UR5 of the zoo, seed 2,
    had such a body: 12 points of two links); it is left out, and said so. Turned by 0.3 rad it is kept."""
    joints = [
        Joint("revolute", (0, 0, 1), (0, 0, 0.15)),
        Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5),
        Joint("revolute", (1, 0, 0), (0, 0, 0.75), amplitude=amplitude, cycles=2.3),
    ]
    m = chain(joints, frames=80)
    keep = np.flatnonzero((m.label < 3) | (np.cumsum(m.label == 3) <= 15))
    L = learn(Tracks3D.create(m.tracks.points[:, keep], m.tracks.visible[:, keep]))
    dropped = [d for d in L.diagnostics if d.kind == "dropped"]
    if kept:
        assert len(L.bodies) == 4 and len(L.chain.joints) == 3 and not dropped
        _assert_bodies_match(L, m.label[keep])
    else:
        assert len(L.bodies) == 3 and len(L.chain.joints) == 2
        assert [d.evidence["keypoints"] for d in dropped] == [15] and "weakly" not in dropped[0].message
        assert "end of the chain" in dropped[0].message
        assert (L.labels[m.label[keep] == 3] == -1).mean() > 0.8  # a few fit the link before it


def test_a_body_left_with_a_minority_of_its_keypoints_is_dropped(monkeypatch):
    """Near a joint that turns little, clustering can put points of two links into one cluster (the demo's
    wrist 2 and 3); reassignment gives most of them to the links they move with, but a few can stay: the spurious
    body's own joint values, free in every frame, fit a handful of points' noise (the demo kept 11 of 98). A body
    left with less than half of its clustered keypoints is dropped and learning runs again without it."""
    import services.structure.learn as learn_module

    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, points_per_body=60, frames=80)
    clustered, reassigned = learn_module.cl.quasi_cliques, learn_module.reassign
    mixed = np.r_[np.flatnonzero(m.label == 1)[:30], np.flatnonzero(m.label == 2)[:30]]

    def mixing(*args, **kwargs):  # one cluster of half of link 1's points and half of link 2's
        got = clustered(*args, **kwargs)
        labels = np.where(got.labels >= 0, m.label, -1)
        labels[mixed] = 3
        return dataclasses.replace(got, labels=labels)

    def keeping_a_few(model, *args, **kwargs):  # the first reassignment leaves 15 of them (> min_body) on it
        got = reassigned(model, *args, **kwargs)
        if len(model.children) == 3:
            few = mixed[::4]
            got = dataclasses.replace(got, body=np.where(np.isin(np.arange(len(got.body)), few), 3, got.body))
        return got

    monkeypatch.setattr(learn_module.cl, "quasi_cliques", mixing)
    monkeypatch.setattr(learn_module, "reassign", keeping_a_few)
    L = learn(m.tracks)
    assert len(L.bodies) == 3 and len(L.chain.joints) == 2
    _assert_bodies_match(L, m.label)
    assert (L.labels[mixed] >= 0).mean() > 0.9  # the mixed cluster's points went back to their links


def _with_a_cluster_at_the_elbow(monkeypatch, across: float):
    """A two-joint chain and 12 points of link 2 within ``across`` m of the second joint's axis (points that
    hardly move about the joint), which clustering is made to give as a cluster of their own: the tracks and
    their true bodies."""
    import services.structure.learn as learn_module

    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("revolute", (0, 1, 0), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, frames=80)
    rng = np.random.default_rng(3)
    near = np.c_[rng.uniform(-across, across, 12), rng.uniform(-0.1, 0.1, 12), 0.45 + rng.uniform(-across, across, 12)]
    pose = m.poses[2]
    P = near @ np.swapaxes(pose[:, :3, :3], 1, 2) + pose[:, None, :3, 3] + rng.normal(0, 0.001, (len(pose), 12, 3))
    tracks = Tracks3D.create(
        np.concatenate([m.tracks.points, P.astype(np.float32)], 1),
        np.concatenate([m.tracks.visible, np.ones((len(pose), 12), bool)], 1),
    )
    clustered = learn_module.cl.quasi_cliques

    def own(*args, **kwargs):  # the points near the axis as a cluster of their own
        got = clustered(*args, **kwargs)
        return dataclasses.replace(got, labels=np.r_[np.where(got.labels[: len(m.label)] >= 0, m.label, -1), [3] * 12])

    monkeypatch.setattr(learn_module.cl, "quasi_cliques", own)
    return tracks, np.r_[m.label, np.full(12, 2)]


def test_a_cluster_whose_points_lie_on_a_line_is_no_body(monkeypatch):
    """Points along a joint's axis, 3 mm across it: on a line, they pose no frame, and learning ended in an
    IndexError. They are no body; the links are learned as they are."""
    tracks, label = _with_a_cluster_at_the_elbow(monkeypatch, 0.003)
    L = learn(tracks)
    assert len(L.bodies) == 3 and len(L.chain.joints) == 2
    _assert_bodies_match(L, label)


def test_a_cluster_rigid_with_both_sides_of_a_joint_does_not_join_them(monkeypatch):
    """Points 1 cm across the elbow's axis fit rigid against link 1 and against the rest of link 2. Merged
    transitively, the two links became one body moving with 2 degrees of freedom, and the chain lost both
    joints; two large clusters that move against each other are kept apart, and the small one joins the link
    it fits best."""
    tracks, label = _with_a_cluster_at_the_elbow(monkeypatch, 0.01)
    L = learn(tracks)
    assert len(L.bodies) == 3 and len(L.chain.joints) == 2
    _assert_bodies_match(L, label)
    merged = learn(tracks, LearnConfig(apart_min_tracks=10**6))  # every rigid pair merged, as before
    assert len(merged.bodies) == 2 and not merged.chain.joints


def test_a_small_body_no_joint_joins_is_dropped_saying_why():
    """Twelve keypoints that move together but with no joint to anything (a few points of several links that
    clustered together, tracked astray): a body of their own, which no single joint joins to the chain. Learning
    drops it and says so, and the arm's joint is learned as before."""
    m = chain([Joint("revolute", (0, 1, 0), (0, 0, 0.15))], noise=0.001)
    rng = np.random.default_rng(5)
    frames = m.tracks.frames
    k = np.linspace(0, 1, frames)[:, None]
    wobble = Rotation.from_rotvec(0.4 * np.c_[np.sin(7 * k), np.cos(5 * k) - 1, np.sin(3 * k)]).as_matrix()
    stray = np.array([0.5, 0.0, 0.3]) + rng.uniform(-0.03, 0.03, (12, 3))
    P = np.einsum("kij,nj->kni", wobble, stray - stray.mean(0)) + stray.mean(0) + 0.05 * np.sin(4 * k)[:, None]
    P += rng.normal(0, 0.001, P.shape)
    points = np.concatenate([m.tracks.points, P.astype(np.float32)], axis=1)
    visible = np.concatenate([m.tracks.visible, np.ones((frames, 12), bool)], axis=1)
    learned = learn(Tracks3D.create(points, visible))
    assert len(learned.bodies) == 2 and [j.type for j in learned.chain.joints] == ["revolute"]
    assert (learned.labels[-12:] < 0).all()
    (note,) = [d for d in learned.diagnostics if "no single joint joins" in d.message]
    assert note.kind == "dropped" and note.evidence["keypoints"] == 12


@pytest.mark.parametrize("on_axis", [False, True])
def test_a_small_link_tracked_worse_in_motion_than_still_gets_its_own_body(on_axis):
    """A small end link (12 keypoints within 8 cm) whose tracks are 1 mm noisy standing still and 2 mm off moving,
    as a small part turning fast is tracked (the zoo's gantry tool: 2.9 mm off in motion, its pairs' distances
    varying twice what the still frames expect): its pairs fail the rigidity test, it forms no cluster, and the
    link was reported as part of the one before. Clustered again at a few times the noise (the second look), its
    tracks form the body, joined to the chain by its own revolute joint. Centred on its joint's axis (the gantry's
    tool, a bar turning about its middle), it moves 10 mm RMS for its 0.4 rad: under 3 times its 4 mm rigid
    limit, yet turned far, and it is kept."""
    joints = [Joint("revolute", (0, 1, 0), (0, 0, 0.15)), Joint("revolute", (0, 0, 1), (0, 0, 0.45), cycles=1.5)]
    m = chain(joints, frames=80, dropout=0.0)
    rng = np.random.default_rng(3)
    small = np.flatnonzero(m.label == 2)[:12]
    keep = np.concatenate([np.flatnonzero(m.label < 2), small])
    centre = m.tracks.points[0, small].mean(0)
    P = m.tracks.points[:, keep].astype(np.float64)
    middle = np.array([0.0, 0.0, centre[2]]) if on_axis else centre
    X = middle + 0.4 * (P[0, -12:] - centre)  # a link 8 cm across, moved by its link's poses
    P[:, -12:] = np.einsum("kij,nj->kni", m.poses[2][:, :3, :3], X) + m.poses[2][:, None, :3, 3]
    k = np.linspace(0, 1, len(P))[:, None, None]
    phase, freq = rng.uniform(0, 2 * np.pi, (2, 1, 12, 3)), rng.uniform(2, 5, (1, 12, 3))
    P[:, -12:] += 0.002 * np.sin(2 * np.pi * freq * k + phase[0])  # drift, not jitter: a tracker's error
    still = np.repeat(P[:1], 20, 0) + rng.normal(0, 0.001, (20, len(keep), 3))
    points = np.concatenate([still, P]).astype(np.float32)
    tracks = Tracks3D.create(points, np.ones(points.shape[:2], bool))
    L = learn(tracks, static_frames=20)
    assert len(L.bodies) == 3 and [j.type for j in L.chain.joints] == ["revolute", "revolute"]
    _assert_bodies_match(L, m.label[keep])
    j = L.chain.joints[1]
    assert np.degrees(angle_between(j.axis, (0, 0, 1), undirected=True)) < 3


def test_a_mechanism_with_no_still_keypoint_hangs_from_the_world_and_says_so():
    """Nothing of the still scene tracked (an untextured floor; dm_control's acrobot hangs in the air): the world,
    which the calibrated cameras fix, is the base. The chain, its axes and values are as with a tracked base; the
    model's base has no keypoints, the model says why, and it estimates."""
    joints = [Joint("revolute", (0, 0, 1), (0, 0, 0.15)), Joint("prismatic", (1, 0, 0), cycles=1.5, amplitude=0.1)]
    m = chain(joints, frames=80)
    moving = np.flatnonzero(m.label != 0)
    tracks = Tracks3D.create(m.tracks.points[:, moving], m.tracks.visible[:, moving])
    learned = learn(tracks)

    assert [j.type for j in learned.chain.joints] == ["revolute", "prismatic"]
    assert learned.chain.order[0] == learned.base and not (learned.labels == learned.base).any()
    for j, truth in zip(learned.chain.joints, joints, strict=True):
        assert np.degrees(angle_between(j.axis, truth.axis, undirected=True)) < 0.5
    assert np.degrees(_values_error(learned.joint_values[:, 0], m.values[:, 0])) < 0.5
    assert _values_error(learned.joint_values[:, 1], m.values[:, 1]) < 0.002
    doc = build_model(learned, tracks, []).doc
    assert doc["bodies"][0] == {"id": 0, "stationary": True, "keypoints": 0}
    assert [d["kind"] for d in doc["diagnostics"]].count("world_base") == 1
    est = estimate(learned.kinematics, tracks.points[40], tracks.visible[40])  # one frame alone, from zero
    assert np.abs(est.positions - learned.joint_values[40]).max() < 0.002
    # with the base's keypoints, no such diagnostic
    assert "world_base" not in [d.kind for d in learn(m.tracks).diagnostics]
