"""The batched chain estimator: its normal equations against a numerical Jacobian, frames solved independently,
robustness to wrong keypoints, and joints that cannot be observed."""

import dataclasses
import warnings

import numpy as np
import pytest

from services.structure.estimator import REFINE_FRAMES, estimate, estimate_frames, normal_equations
from services.structure.kinematics import KinematicModel, moves
from tests.unit.structure.synthetic import Joint, chain, true_model

JOINTS = [
    Joint("revolute", (0, 0, 1), (0, 0, 0.15), cycles=0.8),
    Joint("prismatic", (1, 0, 0), amplitude=0.1, cycles=1.1),
    Joint("revolute", (0, 1, 0), (0, 0, 0.75), amplitude=0.5, cycles=1.9),
]


def _predict(model, q):
    poses = model.poses(q)
    out = np.empty((len(q), len(model.X), 3))
    for b, (R, t) in poses.items():
        on = model.body == b
        out[:, on] = model.X[on] @ np.swapaxes(R, -1, -2) + t[:, None]
    return out


def test_normal_equations_match_a_numerical_jacobian(rng):
    m = chain(JOINTS, frames=6)
    model = true_model(m)
    order = np.argsort(model.body, kind="stable")
    model = dataclasses.replace(model, X=model.X[order], body=model.body[order])
    spans = {
        b: slice(int(np.flatnonzero(model.body == b)[0]), int(np.flatnonzero(model.body == b)[-1]) + 1)
        for b in range(4)
    }
    q = rng.normal(0, 0.3, (6, 3))
    pred = _predict(model, q)
    Y = pred + rng.normal(0, 0.01, pred.shape)
    w = rng.random(pred.shape[:2])
    H, g = normal_equations(model, model.poses(q), spans, pred, Y, w, moves(model, spans))
    jac = np.empty((*pred.shape, 3))
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = 1e-7
        jac[..., j] = (_predict(model, q + dq) - _predict(model, q - dq)) / 2e-7
    H_num = np.einsum("fn,fnia,fnib->fab", w, jac, jac)
    g_num = np.einsum("fn,fnia,fni->fa", w, jac, Y - pred)
    np.testing.assert_allclose(H, H_num, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(g, g_num, rtol=1e-6, atol=1e-9)


def test_frames_are_estimated_as_if_one_at_a_time():
    m = chain(JOINTS, frames=3 * REFINE_FRAMES, noise=0.001)  # refined a block of frames at a time
    model = true_model(m)
    together = estimate_frames(model, m.tracks.points, m.tracks.visible)
    for k in (3, REFINE_FRAMES - 1, REFINE_FRAMES, 2 * REFINE_FRAMES + 7):
        alone = estimate(model, m.tracks.points[k].astype(float), m.tracks.visible[k])
        np.testing.assert_allclose(together.positions[k], alone.positions, atol=1e-7)
        assert abs(together.residual_mm[k] - alone.residual_mm) < 1e-6
    err = np.abs(together.positions - m.values)
    assert np.degrees(err[:, [0, 2]]).max() < 0.3 and err[:, 1].max() < 0.001


def test_wrong_keypoints_do_not_pull_the_estimate(rng):
    m = chain(JOINTS, frames=30, noise=0.001)
    model = true_model(m)
    k = 20
    Y = m.tracks.points[k].astype(float)
    wrong = rng.choice(len(Y), len(Y) // 10, replace=False)  # a tenth of the keypoints matched to the wrong place
    Y[wrong] += rng.normal(0, 0.08, (len(wrong), 3))
    est = estimate(model, Y, np.ones(len(Y), bool))
    assert np.degrees(np.abs(est.positions[[0, 2]] - m.values[k, [0, 2]])).max() < 0.3
    assert abs(est.positions[1] - m.values[k, 1]) < 0.002


def test_a_joint_with_nothing_seen_beyond_it_is_not_observable():
    m = chain(JOINTS, frames=10)
    model = true_model(m)
    seen = m.tracks.visible.copy()
    seen[:, model.body == 3] = False
    seen[4, model.body == 2] = False
    est = estimate_frames(model, m.tracks.points, seen, sequence=True)
    assert np.isnan(est.positions[:, 2]).all() and np.isfinite(est.positions[:, 0]).all()
    assert np.isnan(est.positions[4, 1]) and np.isfinite(np.delete(est.positions[:, 1], 4)).all()
    assert est[4].bodies_missing == [2, 3] and est[5].bodies_missing == [3] and est[5].bodies_seen == [0, 1, 2]


def test_a_joint_without_a_closed_form_starts_from_q0_and_converges():
    m = chain(JOINTS[:2], frames=5, noise=0.0005)
    model = true_model(m)
    seen = m.tracks.visible & (model.body != 1)  # body 1 hidden: joint 0 has no closed form, body 2 still tells it
    q0 = m.values + np.array([0.15, 0.0])
    est = estimate_frames(model, m.tracks.points, seen, q0=q0)
    np.testing.assert_allclose(est.positions[:, 0], m.values[:, 0], atol=np.deg2rad(0.2))


def _turn(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _base_and_link(base, link):
    """A base body and a link on a revolute joint about z through the origin, their keypoints ``base``, ``link``."""
    return KinematicModel(
        X=np.r_[base, link],
        body=np.repeat([0, 1], [len(base), len(link)]),
        base=0,
        joint_types=["revolute"],
        parents=[0],
        children=[1],
        axes=np.array([[0.0, 0.0, 1.0]]),
        points=np.zeros((1, 3)),
    )


def _slender_arm(rng, angle):
    """A base and a link 40 cm long and a few mm thick on a revolute joint about z, its keypoints turned by
    ``angle``; 2 mm noise."""
    base = rng.uniform(-0.2, 0.2, (30, 3)) * [1, 1, 0.1]
    link = np.c_[rng.uniform(0.2, 0.6, 30), rng.normal(0, 0.002, 30), 0.3 + rng.normal(0, 0.002, 30)]
    Y = np.r_[base, link @ _turn(angle).T] + rng.normal(0, 0.002, (60, 3))
    return _base_and_link(base, link), Y


def test_a_link_seen_by_a_few_keypoints_one_mismatched_gets_its_angle(rng):
    # the gateway's failure: a slender link found by 6 of its keypoints, one matched to where another turn of the
    # joint would put it; a Kabsch pose of the 6 can be half a turn out about the link's length, and the
    # refinement started there ended 100-360 deg off (in about 1 of 12 of these)
    for _ in range(100):
        angle = rng.uniform(-np.pi, np.pi)
        model, Y = _slender_arm(rng, angle)
        seen = np.r_[np.ones(30, bool), np.zeros(30, bool)]
        found = 30 + rng.choice(30, 6, replace=False)
        seen[found] = True
        wrong = angle + rng.uniform(2.0, 3.1) * rng.choice([-1, 1])
        c, s = np.cos(wrong), np.sin(wrong)
        Y[found[0]] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ model.X[found[0]]
        est = estimate(model, Y, seen)
        assert -np.pi < est.positions[0] <= np.pi
        assert np.degrees(abs(np.angle(np.exp(1j * (est.positions[0] - angle))))) < 1.0, np.degrees(angle)


def test_a_keypoint_found_far_off_among_a_few_does_not_move_the_angle(rng):
    # the gateway's failure: a link found by 6 of its keypoints in an image set, one of them about 1 m from
    # where it is; the soft-L1 loss still pulls such a keypoint as hard as an inlier at its scale, and the
    # answer was 2-4 deg off. With it, the answer must be the one without it.
    moved = []
    for _ in range(50):
        model, Y = _slender_arm(rng, rng.uniform(-np.pi, np.pi))
        seen = np.r_[np.ones(30, bool), np.zeros(30, bool)]
        found = 30 + rng.choice(30, 6, replace=False)
        seen[found] = True
        without = seen.copy()
        without[found[0]] = False
        off = rng.normal(size=3)
        Y[found[0]] += off / np.linalg.norm(off)
        a, b = estimate(model, Y, seen).positions[0], estimate(model, Y, without).positions[0]
        moved.append(np.degrees(abs(np.angle(np.exp(1j * (a - b))))))
    assert np.max(moved) < 1e-3, np.round(moved, 3)


@pytest.mark.parametrize(
    ("radii", "turn_deg", "up", "bound_deg"),
    [
        ((0.023, 0.060, 0.122, 0.388), 116, 0.26, 3.0),  # off its circle, where 116 deg more would put it
        ((0.059, 0.094, 0.095, 0.383), -9, 0.015, 2.0),  # on its circle, 9 deg out
    ],
)
def test_a_far_keypoint_seen_wrong_does_not_outweigh_near_ones(rng, radii, turn_deg, up, bound_deg):
    # the gateway's failures with a link found by a few keypoints near the joint's axis and one far from it, seen
    # in the wrong place: off its circle (the soft-L1 refinement went from the right start to where the far one
    # fits, its long lever outweighing the near ones: 111-139 deg off), or on its circle a few degrees out (it
    # outvoted them in the closed form: 7 deg off). The bounds allow for the noise of 3 keypoints near the axis.
    n = len(radii)
    for _ in range(50):
        base = rng.uniform(-0.2, 0.2, (30, 3)) * [1, 1, 0.1]
        phase = rng.uniform(0, 2 * np.pi, n)
        link = np.c_[np.multiply(radii, np.cos(phase)), np.multiply(radii, np.sin(phase)), 0.3 + rng.normal(0, 0.01, n)]
        model = _base_and_link(base, link)
        angle = rng.uniform(-np.pi, np.pi)
        Y = np.r_[base, link @ _turn(angle).T] + rng.normal(0, 0.001, (30 + n, 3))
        Y[-1] = _turn(angle + np.radians(turn_deg)) @ link[-1] + [0, 0, up]
        est = estimate(model, Y, np.ones(30 + n, bool))
        assert np.degrees(abs(np.angle(np.exp(1j * (est.positions[0] - angle))))) < bound_deg


def test_revolute_values_come_back_within_half_a_turn():
    m = chain(JOINTS[:2], frames=5, noise=0.0005)
    model = true_model(m)
    seen = m.tracks.visible & (model.body != 1)  # no closed form for joint 0: the start is q0, a full turn out
    est = estimate_frames(model, m.tracks.points, seen, q0=m.values + np.array([2 * np.pi + 0.1, 0.0]))
    np.testing.assert_allclose(est.positions[:, 0], m.values[:, 0], atol=np.deg2rad(0.2))


def test_a_model_without_joints_estimates_no_values():
    """Learning can end with bodies but no joint (two links that clustering could not tell apart move with two
    degrees of freedom against the base): the estimate is then no joint values, not an error."""
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))], frames=10)
    base_only = dataclasses.replace(
        true_model(m), joint_types=[], parents=[], children=[], axes=np.zeros((0, 3)), points=np.zeros((0, 3))
    )
    est = estimate_frames(base_only, m.tracks.points, m.tracks.visible)
    assert est.positions.shape == (10, 0)
    assert len(estimate(base_only, m.tracks.points[3], m.tracks.visible[3]).positions) == 0


def test_a_model_without_joints_estimates_nothing_and_warns_nothing():
    """A learn that joined no body to the base (a floating base) still serves: no values, no numpy warnings."""
    X = np.random.default_rng(0).uniform(-0.1, 0.1, (12, 3))
    model = KinematicModel(X=X, body=np.zeros(12, int), base=0, joint_types=[], parents=[], children=[],
                           axes=np.zeros((0, 3)), points=np.zeros((0, 3)))  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = estimate_frames(model, np.full((3, 12, 3), np.nan), np.zeros((3, 12), bool))
    assert got.positions.shape == (3, 0) and np.isnan(got.residual_mm).all()
