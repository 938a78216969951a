"""The servo's pure core: a PD law on joint estimates (position-based visual servoing in joint space) and when
to stop. No bus, no clock: every time is given.

The mechanism takes position targets. Each estimate ``q`` (J,) at stamp ``t`` gives the error ``e = target - q``
and its rate ``de/dt`` from the previous estimate, low-pass filtered (time constant ``rate_filter_s``); the
commanded velocity is ``v = Kp e + Kd de/dt`` (clipped to ``max_speed``, and its step per estimate to ``max_step``, so the estimates can follow the motion whatever their
rate), integrated into the position target
sent: ``c <- clip(c + v dt, lo, hi)``, ``dt`` the time between the two estimates. On a mechanism that follows
its targets, ``dq/dt = v`` and the loop is about first order with time constant ``(1 + Kd) / Kp``: no
overshoot, and the integration takes the error to zero. The filter keeps the derivative from feeding the
estimates' delay back at full gain (with ``Kd >= 1`` and a delay of one estimate, an unfiltered difference
would oscillate).

The loop stops when every joint's error has stayed within ``tolerance`` for ``hold`` estimates in a row
(converged), when ``timeout_s`` has passed, or when no fresh estimate came for ``stale_s`` (lost): an estimate
older than ``stale_s`` when it arrives, or one that does not see every controlled joint, is never acted on.

Where ``anchored`` is asked, the final approach (every joint within ``ANCHOR_REACH`` tolerances of the target)
goes on anchored estimates alone (found from the model's reference frame alone, not followed from the last
frame set: the following drifts over a far motion, and a followed estimate of a still mechanism can be half a
degree off an anchored one): a followed estimate there is not acted on, an anchored one moves the target by its
whole error, and the first anchored one within tolerance ends the loop (converged). Where no anchored estimate
came for ``ANCHOR_WAIT_S`` of the final approach (a cold start that cannot place the mechanism, far out of the
learned range), it goes on followed estimates as without ``anchored``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

Verdict = Literal["converged", "timeout", "lost"]
MAX_STEP_S = 0.5  # a longer gap between two estimates moves the target as if it were this long
SETTLE_S = 0.5  # after the target moved, the mechanism stands where it was sent (a final approach's small step)
ANCHOR_REACH = 5.0  # tolerances from the target where the final approach goes on anchored estimates alone
ANCHOR_WAIT_S = 15.0  # ... while one came this recently (the UR5's take 5-7 s to come here)


@dataclass(frozen=True)
class Gains:
    """Per joint (J,): ``kp`` 1/s, ``kd`` (dimensionless), ``max_speed`` rad/s or m/s."""

    kp: np.ndarray
    kd: np.ndarray
    max_speed: np.ndarray
    max_step: np.ndarray | None = None  # (J,) the most the target moves per estimate: the estimates must follow
    rate_filter_s: float = 0.5

    @classmethod
    def of(
        cls,
        joints: int,
        kp: float | list[float],
        kd: float | list[float],
        max_speed: float,
        max_step: np.ndarray | None = None,
    ) -> Gains:
        """Gains for ``joints`` joints: one value for all, or one per joint; raises ``ValueError``."""
        out = []
        for name, value in (("kp", kp), ("kd", kd)):
            a = np.broadcast_to(np.asarray(value, float), (joints,)) if np.ndim(value) == 0 else np.asarray(value)
            if a.shape != (joints,) or not np.isfinite(a).all() or (a < 0).any():
                raise ValueError(f"{name} must be one non-negative number or {joints} of them, got {value}")
            out.append(a.astype(float))
        if not np.isfinite(max_speed) or max_speed <= 0:
            raise ValueError(f"max_speed must be a positive number, got {max_speed}")
        if max_step is not None and (np.shape(max_step) != (joints,) or not (np.asarray(max_step) > 0).all()):
            raise ValueError(f"max_step must be {joints} positive numbers, got {max_step}")
        return cls(out[0], out[1], np.full(joints, float(max_speed)), max_step)


@dataclass(frozen=True)
class Stopping:
    tolerance: np.ndarray  # (J,) rad or m
    hold: int = 3  # estimates in a row within tolerance
    timeout_s: float = 60.0
    stale_s: float = 1.0
    anchored: bool = False  # the final approach on anchored estimates alone (module docstring)


@dataclass(frozen=True)
class ServoState:
    """The loop between estimates: the position target last sent (``command``), the last estimate looked at (its
    stamp and error) and whether it was acted on, how many estimates in a row were within tolerance (whether an
    anchored one was, in the final approach), and when the loop started and last got a fresh estimate (the
    caller's clock)."""

    command: np.ndarray
    started: float
    fresh: float
    stamp: float | None = None
    error: np.ndarray | None = None
    rate: np.ndarray | None = None  # de/dt, filtered
    within: int = 0
    settled: bool = False  # an anchored estimate within tolerance (the final approach's end)
    acted: bool = True
    moved: float = -np.inf  # when the target last moved (the caller's clock)
    waiting: float | None = None  # since when the final approach has waited for an anchored estimate

    @classmethod
    def start(cls, command: np.ndarray, now: float) -> ServoState:
        return cls(np.asarray(command, float).copy(), now, now)


def pd_velocity(error: np.ndarray, rate: np.ndarray, gains: Gains) -> np.ndarray:
    """``Kp e + Kd de/dt``, clipped to the gains' speed limits."""
    return np.clip(gains.kp * error + gains.kd * rate, -gains.max_speed, gains.max_speed)


def usable(
    q: np.ndarray, stamp: float, now: float, stopping: Stopping, state: ServoState | None = None, anchored: bool = False
) -> bool:
    """Whether an estimate may be acted on: every joint seen and not older than ``stale_s`` at ``now``; an
    anchored one (slow to come) also where its frame set was taken ``SETTLE_S`` after the target last moved
    (``state``'s): it shows the mechanism where it stands."""
    if not np.isfinite(q).all():
        return False
    standing = anchored and state is not None and stamp >= state.moved + SETTLE_S
    return now - stamp <= stopping.stale_s or standing


def step(
    state: ServoState,
    q: np.ndarray,
    stamp: float,
    now: float,
    target: np.ndarray,
    gains: Gains,
    lo: np.ndarray,
    hi: np.ndarray,
    stopping: Stopping,
    anchored: bool = False,
) -> ServoState:
    """The loop after a usable estimate ``q`` (J,) of stamp ``stamp`` (``anchored`` or followed): the new
    position target (``state.command``, within ``[lo, hi]``), the error and the count within tolerance. Where
    ``stopping.anchored`` asks for it, within ``ANCHOR_REACH`` tolerances of the target (the final approach) a
    followed estimate is not acted on (``acted`` False), an anchored one moves the target by its whole error or,
    within tolerance, settles the loop. An estimate not newer than the last one looked at changes nothing."""
    if state.stamp is not None and stamp <= state.stamp:
        return state
    error = np.asarray(target, float) - np.asarray(q, float)
    if state.stamp is None or state.error is None or state.rate is None:
        dt, rate = 0.0, np.zeros_like(error)
    else:
        gap = stamp - state.stamp
        dt = min(gap, MAX_STEP_S)
        rate = state.rate + dt / (gains.rate_filter_s + dt) * ((error - state.error) / gap - state.rate)
    inside = bool((np.abs(error) <= stopping.tolerance).all())
    final = stopping.anchored and (np.abs(error) <= ANCHOR_REACH * stopping.tolerance).all()
    waiting = None if not final else now if anchored or state.waiting is None else state.waiting
    if final and not given_up(state, now):
        if not anchored:
            return replace(state, stamp=stamp, error=error, rate=rate, fresh=now, acted=False, waiting=waiting)
        if inside:
            return replace(
                state, stamp=stamp, error=error, rate=rate, fresh=now, settled=True, acted=True, waiting=waiting
            )
        move = error
    else:
        move = pd_velocity(error, rate, gains) * dt
    if gains.max_step is not None:
        move = np.clip(move, -gains.max_step, gains.max_step)
    command = np.clip(state.command + move, lo, hi)
    within = state.within + 1 if inside else 0
    moved = now if (command != state.command).any() else state.moved
    return replace(
        state,
        command=command,
        stamp=stamp,
        error=error,
        rate=rate,
        within=within,
        fresh=now,
        acted=True,
        moved=moved,
        waiting=waiting,
    )


def given_up(state: ServoState, now: float) -> bool:
    """Whether the final approach has waited ``ANCHOR_WAIT_S`` for an anchored estimate in vain."""
    return state.waiting is not None and now - state.waiting > ANCHOR_WAIT_S


def verdict(state: ServoState, now: float, stopping: Stopping) -> Verdict | None:
    """Why the loop stops at ``now``, or None while it goes on."""
    if state.settled or (state.within >= stopping.hold and (not stopping.anchored or given_up(state, now))):
        return "converged"
    if now - state.fresh > stopping.stale_s:
        return "lost"
    if now - state.started > stopping.timeout_s:
        return "timeout"
    return None


def settling_time(t: np.ndarray, error: np.ndarray, band: np.ndarray) -> float | None:
    """The time (from ``t[0]``) after which every joint's error (T, J) stayed within ``band`` (J,) to the end,
    None where the last one is outside it."""
    outside = (np.abs(error) > band).any(1)
    if outside[-1]:
        return None
    if not outside.any():
        return 0.0
    return float(t[np.flatnonzero(outside)[-1] + 1] - t[0])
