"""The servo's PD core on a simulated mechanism that follows its position targets, and when it stops."""

import numpy as np
import pytest

from services.control import pd
from services.control.joint_map import MapError, fit_map
from shared.messages import JointState

LO, HI = np.full(2, -2.0), np.full(2, 2.0)


def _loop(kp, kd, target, start, dt=0.1, delay=1, steps=400, noise=0.0, max_speed=10.0, rng=None):
    """Close the loop on a mechanism that stands at the target sent ``delay`` estimates ago; (times, positions)."""
    gains = pd.Gains.of(2, kp, kd, max_speed)
    stopping = pd.Stopping(np.radians([0.2, 0.2]), hold=3, timeout_s=1e9, stale_s=1.0)
    state = pd.ServoState.start(np.array(start, float), 0.0)
    sent = [state.command] * (delay + 1)
    q, t, path = np.array(start, float), 0.0, []
    for _ in range(steps):
        t += dt
        q = sent[-1 - delay]
        est = q + (rng.normal(0, noise, 2) if noise else 0.0)
        state = pd.step(state, est, t, t, np.array(target), gains, LO, HI, stopping)
        sent.append(state.command)
        path.append(q)
    return np.arange(1, steps + 1) * dt, np.array(path), state


def test_the_loop_converges_as_a_first_order_system_of_time_constant_1_plus_kd_over_kp():
    start, target = np.array([np.pi / 4, np.pi / 4]), np.array([-np.pi / 4, -np.pi / 4])
    t, q, state = _loop(1.0, [1.0, 0.5], target, start, dt=0.02, steps=1500)
    error = np.abs(q - target) / np.abs(start - target)
    for j, tau in enumerate([2.0, 1.5]):
        assert error[np.searchsorted(t, tau), j] == pytest.approx(np.exp(-1), abs=0.03)
    assert (np.diff(np.abs(q - target), axis=0) <= 1e-12).all()  # no overshoot: the error only shrinks
    assert np.abs(q[-1] - target).max() < np.radians(0.01)
    assert state.within >= 3


def test_noisy_estimates_and_a_delay_still_converge_within_tolerance(rng):
    target = np.array([-0.7, 0.3])
    t, q, state = _loop(1.0, [1.0, 0.5], target, [0.7, -0.3], dt=0.15, delay=2, noise=np.radians(0.03), rng=rng)
    assert np.abs(q[-20:] - target).max() < np.radians(0.2)
    assert pd.verdict(state, t[-1], pd.Stopping(np.radians([0.2, 0.2]))) == "converged"


def test_the_final_approach_goes_on_anchored_estimates_alone():
    """Near the target (5 tolerances) followed estimates are not acted on, however they jitter; an anchored one
    moves the target by its whole error, and the first anchored one within tolerance ends the loop. Farther off,
    followed estimates drive the PD law."""
    gains = pd.Gains.of(2, 1.0, 0.5, max_speed=10.0)
    stopping = pd.Stopping(np.radians([0.2, 0.2]), hold=3, timeout_s=1e9, anchored=True)
    target, s = np.zeros(2), pd.ServoState.start(np.zeros(2), 0.0)
    for k, off in enumerate([0.0, 0.0, 0.0, 0.0, 0.5, -0.3]):  # followed: drifted to the target, then jittering
        s = pd.step(s, np.radians([off, 0.0]), 1.0 + k, 1.0 + k, target, gains, LO, HI, stopping)
        assert not s.acted and pd.verdict(s, 1.0 + k, stopping) is None
    np.testing.assert_array_equal(s.command, [0.0, 0.0])
    s = pd.step(s, np.radians([0.7, -0.4]), 8.0, 8.0, target, gains, LO, HI, stopping, anchored=True)
    assert s.acted and pd.verdict(s, 8.0, stopping) is None  # the anchored one shows the drift: corrected
    np.testing.assert_allclose(s.command, np.radians([-0.7, 0.4]))
    s = pd.step(s, np.radians([0.1, 0.1]), 9.0, 9.0, target, gains, LO, HI, stopping, anchored=True)
    assert s.acted and pd.verdict(s, 9.0, stopping) == "converged"  # the settling estimate is one acted on
    far = pd.step(s, np.radians([5.0, 0.0]), 10.0, 10.0, target, gains, LO, HI, stopping)
    assert far.acted and np.abs(far.command - s.command).max() > 0
    plain = pd.Stopping(np.radians([0.2, 0.2]), hold=3, timeout_s=1e9)  # not asked for: hold followed ones
    s = pd.ServoState.start(np.zeros(2), 0.0)
    for k in range(3):
        s = pd.step(s, np.zeros(2), 1.0 + k, 1.0 + k, target, gains, LO, HI, plain)
    assert pd.verdict(s, 3.0, plain) == "converged"


def test_a_final_approach_without_anchored_estimates_goes_on_followed_ones_after_anchor_wait_s():
    gains = pd.Gains.of(2, 1.0, 0.0, max_speed=10.0)
    stopping = pd.Stopping(np.radians([0.2, 0.2]), hold=3, timeout_s=1e9, stale_s=1.0, anchored=True)
    target, s, t = np.zeros(2), pd.ServoState.start(np.zeros(2), 0.0), 0.0
    verdicts = []
    while t < pd.ANCHOR_WAIT_S + 10:  # the arm stands 0.5 deg off; the estimates (followed) say so, never anchored
        t += 0.5
        s = pd.step(s, np.radians([0.5, 0.0]) + s.command, t, t, target, gains, LO, HI, stopping)
        verdicts.append((t, s.acted, pd.verdict(s, t, stopping)))
    assert all(not acted and v is None for tt, acted, v in verdicts if tt <= pd.ANCHOR_WAIT_S)
    assert any(v == "converged" for _, _, v in verdicts)  # then the PD law on followed ones, and their hold
    assert np.abs(s.command[0] + np.radians(0.5)) < np.radians(0.2)


def test_the_speed_limit_and_the_joint_range_bound_the_command():
    gains = pd.Gains.of(2, 1.0, 0.0, max_speed=0.5)
    stopping = pd.Stopping(np.full(2, 1e-3))
    s = pd.ServoState.start(np.array([1.9, 0.0]), 0.0)
    s = pd.step(s, np.array([1.9, 0.0]), 1.0, 1.0, np.array([5.0, -3.0]), gains, LO, HI, stopping)
    s = pd.step(s, np.array([1.9, 0.0]), 1.2, 1.2, np.array([5.0, -3.0]), gains, LO, HI, stopping)
    np.testing.assert_allclose(s.command, [2.0, -0.1])  # range-clipped, then 0.5 rad/s over 0.2 s


def test_the_target_moves_at_most_max_step_per_estimate_however_slow_they_come():
    gains = pd.Gains.of(2, 1.0, 0.0, max_speed=10.0, max_step=np.radians([2.0, 2.0]))
    stopping = pd.Stopping(np.full(2, 1e-3))
    s = pd.ServoState.start(np.zeros(2), 0.0)
    s = pd.step(s, np.zeros(2), 0.0, 0.0, np.array([1.0, -1.0]), gains, LO, HI, stopping)
    s = pd.step(s, np.zeros(2), 0.5, 0.5, np.array([1.0, -1.0]), gains, LO, HI, stopping)
    np.testing.assert_allclose(s.command, np.radians([2.0, -2.0]))


def test_stale_unseen_or_old_estimates_are_never_acted_on_and_a_lost_stream_stops_the_loop():
    stopping = pd.Stopping(np.full(2, 1e-3), stale_s=1.0, timeout_s=30.0)
    assert not pd.usable(np.array([0.1, np.nan]), 10.0, 10.0, stopping)
    assert not pd.usable(np.array([0.1, 0.2]), 10.0, 11.5, stopping)
    assert pd.usable(np.array([0.1, 0.2]), 10.0, 10.5, stopping)
    standing, gains = pd.ServoState.start(np.zeros(2), 0.0), pd.Gains.of(2, 1.0, 0.0, 1.0)
    for t in (7.5, 8.0):  # the first estimate sets the rate, the second moves the target
        standing = pd.step(standing, np.array([0.5, 0.0]), t, t, np.zeros(2), gains, LO, HI, stopping)
    assert standing.moved == 8.0  # an anchored estimate is slow: one of a frame set shot after the target moved
    assert pd.usable(np.array([0.1, 0.2]), 8.0 + pd.SETTLE_S, 11.5, stopping, standing, anchored=True)
    assert not pd.usable(np.array([0.1, 0.2]), 8.0 + pd.SETTLE_S, 11.5, stopping, standing)
    assert not pd.usable(np.array([0.1, 0.2]), 8.1, 11.5, stopping, standing, anchored=True)
    gains = pd.Gains.of(2, 1.0, 0.5, 1.0)
    s = pd.ServoState.start(np.zeros(2), 0.0)
    s = pd.step(s, np.zeros(2), 0.5, 0.5, np.ones(2), gains, LO, HI, stopping)
    again = pd.step(s, np.full(2, 0.3), 0.5, 0.6, np.ones(2), gains, LO, HI, stopping)
    assert again is s  # not newer than the last estimate acted on
    assert pd.verdict(s, 1.4, stopping) is None
    assert pd.verdict(s, 1.6, stopping) == "lost"
    fresh = pd.ServoState.start(np.zeros(2), 0.0)
    assert (
        pd.verdict(pd.step(fresh, np.zeros(2), 29.9, 30.5, np.ones(2), gains, LO, HI, stopping), 30.5, stopping)
        == "timeout"
    )


@pytest.mark.parametrize(
    ("kp", "kd", "speed"), [(-1.0, 0.0, 1.0), ([1.0, 2.0, 3.0], 0.0, 1.0), (1.0, np.nan, 1.0), (1.0, 0.0, 0.0)]
)
def test_bad_gains_are_refused(kp, kd, speed):
    with pytest.raises(ValueError):
        pd.Gains.of(2, kp, kd, speed)


def test_settling_time_is_when_every_error_stays_within_its_band():
    t = np.arange(6.0)
    e = np.array([[5, 5], [2, 3], [0.5, 2], [0.1, 0.5], [0.05, 0.1], [0.0, 0.05]])
    assert pd.settling_time(t, e, np.array([0.2, 0.2])) == 4.0
    assert pd.settling_time(t, e, np.array([10.0, 10.0])) == 0.0
    assert pd.settling_time(t, e[:-2], np.array([0.2, 0.2])) is None


def test_the_joint_map_matches_learned_joints_to_command_joints_with_sign_and_offset():
    c0, step = np.array([0.4, 1.2, 0.05]), np.array([0.05, 0.05, 0.005])
    truth = {0: (1, -1.0), 1: (0, 1.0)}  # learned joint -> (command joint, sign); command joint 2 is not learned
    learned0 = np.array([-(c0[1] - 1.0), c0[0] - 0.4])
    learned = np.tile(learned0, (3, 1))
    for i, (m, sign) in truth.items():
        learned[m, i] += sign * step[m] * 1.02
    jmap = fit_map("v1", ["joint_1", "joint_2"], ["a", "b", "c"], c0, learned0, step, learned)
    np.testing.assert_array_equal(jmap.joint, [1, 0])
    np.testing.assert_array_equal(jmap.sign, [-1, 1])
    np.testing.assert_allclose(jmap.to_command(learned0)[:2], c0[:2])
    assert jmap.to_command(learned0)[2] != jmap.to_command(learned0)[2]  # NaN: no learned joint stands for it
    np.testing.assert_array_equal(jmap.mapped, [True, True, False])

    def estimate(version, names):
        return JointState(version, names, [0.0] * len(names), ["revolute"] * len(names), 0.0, 0.0)

    assert jmap.fits(estimate("v1", ["joint_1", "joint_2"]))
    assert not jmap.fits(estimate("v2", ["joint_1", "joint_2"]))  # a rollback or a new model: probe again
    assert not jmap.fits(estimate("v1", ["joint_1"]))
    still = np.tile(learned0, (3, 1))
    with pytest.raises(MapError, match="not one to one"):
        fit_map("v1", ["joint_1", "joint_2"], ["a", "b", "c"], c0, learned0, step, still)
