"""The servo over the bus (``obik servo``): live joint estimates from ``obik/joints``, position targets to the
live simulator on ``obik/sim/command``, the PD core of :mod:`services.control.pd` in between.

First a probe finds which learned joint stands for which command joint (:func:`probe`,
:func:`~services.control.joint_map.fit_map`): each command joint is stepped alone and the estimates watched.
Then every fresh estimate, mapped to the command joints, moves the position target by the PD law, until the
loop converges, times out or loses the estimate stream; on the last two the mechanism is told to stand where
it is. Estimates and the simulator's replies use one clock (seconds since the epoch): the frame sets' stamps.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from services.control import pd
from services.control.joint_map import JointMap, fit_map
from shared import codec, topics
from shared.messages import JointCommand, JointState, SimState

log = logging.getLogger(__name__)

ARRIVED = {"revolute": 1e-4, "prismatic": 1e-5}  # a joint this close to its target has arrived
POLL_S = 0.02


class ServoError(RuntimeError):
    """The servo cannot run or go on; the message says why (a refused command, no simulator, a bad target)."""


@dataclass(frozen=True)
class ServoConfig:
    """``target``: command joint name -> value (joints not named stay where they stand). Gains per command
    joint or one for all; ``tolerance`` rad (revolute) and m (prismatic)."""

    target: dict[str, float]
    kp: float | list[float] = 1.0
    kd: float | list[float] = 0.5
    max_speed: float = 0.4  # rad/s or m/s: the estimates follow the motion (a few degrees between frame sets)
    tolerance_rad: float = np.radians(0.2)
    tolerance_m: float = 0.0005
    hold: int = 3
    anchored: bool = True  # converged only on an anchored estimate within tolerance (the api's, once still)
    timeout_s: float = 60.0
    stale_s: float = 1.0
    max_step_rad: float = np.radians(2.0)  # per estimate (prismatic: max_step_m)
    max_step_m: float = 0.002
    probe_rad: float = np.radians(3.0)
    probe_m: float = 0.005


@dataclass(frozen=True)
class Record:
    """What a servo run did, by command joint (``names``): per estimate acted on, its time ``t`` (s from the
    first), the estimate, the target sent and the simulator's positions when it took it (T, J); the ``target``;
    the ``verdict``; the simulator's positions at the end (``final``) and the estimate's settling time."""

    names: list[str]
    types: list[str]
    t: np.ndarray
    estimate: np.ndarray
    command: np.ndarray
    truth: np.ndarray
    truth_t: np.ndarray
    target: np.ndarray
    verdict: str
    final: np.ndarray
    settling_s: float | None
    joint_map: JointMap


class SimLink:
    """The live simulator's command queryable."""

    def __init__(self, session: zenoh.Session, timeout_s: float = 2.0) -> None:
        self._session, self._timeout_s = session, timeout_s

    def command(self, positions: dict[str, float]) -> SimState:
        """Send position targets; the simulator's state after taking them. Raises :class:`ServoError` with its
        refusal, or when no simulator answers."""
        payload = codec.encode(JointCommand(positions={k: float(v) for k, v in positions.items()}))
        replies = list(self._session.get(topics.SIM_COMMAND, payload=payload, timeout=self._timeout_s))
        if not replies:
            raise ServoError("no live simulator answers on obik/sim/command (is the sim running with SIM_LIVE?)")
        if replies[0].ok is None:
            raise ServoError(replies[0].err.payload.to_string() if replies[0].err else "the simulator refused")
        return codec.decode(replies[0].ok.payload.to_bytes(), SimState)

    def wait_arrived(self, timeout_s: float = 5.0) -> SimState:
        """Poll until every joint stands at its target (within ``ARRIVED``); the state then."""
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.command({})
            tol = np.array([ARRIVED[t] for t in state.types])
            if (np.abs(np.subtract(state.positions, state.targets)) <= tol).all() or time.monotonic() > deadline:
                return state
            time.sleep(POLL_S)


class EstimateFeed:
    """The newest live estimate on ``obik/joints`` (those with a frame set's stamp), for waiting on."""

    def __init__(self, session: zenoh.Session) -> None:
        self._newest: JointState | None = None
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(topics.JOINTS, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            state = codec.decode(sample.payload.to_bytes(), JointState)
        except codec.CodecError as exc:
            log.warning("skipped an estimate: %s", exc)
            return
        if state.stamp is None:
            return  # an HTTP client's image set, not the live stream
        with self._cond:
            if self._newest is None or self._newest.stamp is None or state.stamp > self._newest.stamp:
                self._newest = state
                self._cond.notify_all()

    def after(self, stamp: float, timeout_s: float) -> JointState | None:
        """The newest estimate of a frame set stamped after ``stamp``, waiting up to ``timeout_s``."""

        def ready() -> bool:
            return self._newest is not None and self._newest.stamp is not None and self._newest.stamp > stamp

        with self._cond:
            self._cond.wait_for(ready, timeout_s)
            return self._newest if ready() else None

    def close(self) -> None:
        self._sub.undeclare()


def _estimate_after(feed: EstimateFeed, stamp: float, timeout_s: float, version: str) -> np.ndarray:
    state = feed.after(stamp, timeout_s)
    if state is None:
        raise ServoError(
            f"no live estimate on obik/joints within {timeout_s:.0f} s (is the api following obik/sim/live?)"
        )
    if state.model_version != version:
        raise ServoError(f"the model changed during the probe ({version} -> {state.model_version}): probe again")
    return np.array(state.position, float)


def probe(link: SimLink, feed: EstimateFeed, config: ServoConfig) -> tuple[JointMap, SimState]:
    """Step each command joint alone (by ``probe_rad`` or ``probe_m``, away from its nearer limit) and back,
    watching the estimates; the joint map (:func:`fit_map`) and the state it leaves the mechanism in (as it
    stood before)."""
    state = link.wait_arrived()
    c0 = np.array(state.targets)
    estimate = feed.after(state.stamp, 3 * config.stale_s + 2.0)
    if estimate is None:
        raise ServoError("no live estimate on obik/joints (is the api following obik/sim/live with a model?)")
    learned0 = np.array(estimate.position, float)
    steps, learned = [], []
    for m, (name, kind, (lo, hi)) in enumerate(zip(state.names, state.types, state.ranges, strict=True)):
        size = config.probe_rad if kind == "revolute" else config.probe_m
        step = size if c0[m] + size <= hi or c0[m] - size < lo else -size
        link.command({name: c0[m] + step})
        moved = link.wait_arrived()
        learned.append(_estimate_after(feed, moved.stamp, 3 * config.stale_s, estimate.model_version))
        steps.append(step)
        link.command({name: c0[m]})
    back = link.wait_arrived()
    jmap = fit_map(estimate.model_version, estimate.name, state.names, c0, learned0, np.array(steps), np.array(learned))
    log.info(
        "joint map: %s",
        ", ".join(f"{n}->{jmap.command_names[j]}" for n, j in zip(jmap.model_names, jmap.joint, strict=True)),
    )
    return jmap, back


def target_vector(state: SimState, jmap: JointMap, target: dict[str, float]) -> np.ndarray:
    """The target (J,) of every command joint: ``target``'s values, the others where they stand. A name of the
    mechanism's joints takes its value as is; a learned joint's name (``joint_1``, ...) in the learned coordinates
    (0 at the model's reference configuration, the learned axis sign), mapped to its command joint. Raises
    :class:`ServoError` for an unknown or doubly named joint, a value outside its joint's range, or a joint no
    learned joint stands for."""
    out = np.array(state.targets, float)
    named: set[int] = set()
    for name, value in target.items():
        if name in state.names and name in jmap.model_names:
            raise ServoError(f"joint {name!r} is both a learned joint and one of the mechanism's: rename one")
        if name in jmap.model_names:
            i = jmap.model_names.index(name)
            j, value = int(jmap.joint[i]), float(jmap.sign[i] * value + jmap.offset[i])
        elif name in state.names:
            j = state.names.index(name)
            if not jmap.mapped[j]:
                raise ServoError(f"joint {name!r} has no learned joint standing for it: it cannot be servoed")
        else:
            raise ServoError(f"unknown joint {name!r}: the mechanism has {state.names}, the model {jmap.model_names}")
        if j in named:
            raise ServoError(f"joint {state.names[j]!r} is given two targets")
        lo, hi = state.ranges[j]
        if not (np.isfinite(value) and lo <= value <= hi):
            raise ServoError(f"target {name}={value:.6g} puts {state.names[j]} outside its range [{lo:.4g}, {hi:.4g}]")
        named.add(j)
        out[j] = value
    return out


def servo(session: zenoh.Session, config: ServoConfig, jmap: JointMap | None = None) -> Record:
    """Probe (unless given the ``jmap`` of an earlier probe), then servo to ``config.target`` (module
    docstring); the record of the run. Raises :class:`ServoError` where it cannot start or the simulator refuses
    a command."""
    link, feed = SimLink(session), EstimateFeed(session)
    try:
        if jmap is None:
            jmap, state = probe(link, feed, config)
        else:
            state = link.wait_arrived()
        names, types = state.names, state.types
        target = target_vector(state, jmap, config.target)
        steps = np.array([config.max_step_rad if t == "revolute" else config.max_step_m for t in types])
        gains = pd.Gains.of(len(names), config.kp, config.kd, config.max_speed, steps)
        tolerance = np.array([config.tolerance_rad if t == "revolute" else config.tolerance_m for t in types])
        stopping = pd.Stopping(tolerance, config.hold, config.timeout_s, config.stale_s, config.anchored)
        lo, hi = np.array(state.ranges).T
        loop = pd.ServoState.start(np.array(state.targets), time.time())
        rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, float]] = []
        verdict: pd.Verdict | None = None
        seen = loop.started  # the newest estimate's stamp looked at, usable or not: each is looked at once
        while verdict is None:
            estimate = feed.after(seen, config.stale_s)
            now = time.time()
            if estimate is not None and estimate.stamp is not None:
                seen = estimate.stamp
                if not jmap.fits(estimate):
                    raise ServoError(
                        f"the model changed since the probe ({jmap.model_version} -> {estimate.model_version}): "
                        "probe again"
                    )
                q = jmap.to_command(np.array(estimate.position, float))
                q[~jmap.mapped] = target[~jmap.mapped]
                if pd.usable(q, estimate.stamp, now, stopping, loop, estimate.anchored):
                    loop = pd.step(loop, q, estimate.stamp, now, target, gains, lo, hi, stopping, estimate.anchored)
                    taken = link.command(
                        {n: float(v) for n, v, m in zip(names, loop.command, jmap.mapped, strict=True) if m}
                    )
                    if loop.acted:  # in the final approach, a followed estimate is not
                        rows.append((estimate.stamp, q, loop.command, np.array(taken.positions), taken.stamp))
            verdict = pd.verdict(loop, time.time(), stopping)
        if verdict != "converged":
            log.warning("servo stopped: %s; the mechanism is told to stand", verdict)
            standing = link.command({})
            link.command(dict(zip(names, standing.positions, strict=True)))
        final = link.wait_arrived()
    finally:
        feed.close()
    t0 = rows[0][0] if rows else 0.0
    t = np.array([r[0] - t0 for r in rows])
    est = np.array([r[1] for r in rows]).reshape(-1, len(names))
    settling = pd.settling_time(t, est - target, tolerance) if len(rows) else None
    return Record(
        names=names,
        types=types,
        t=t,
        estimate=est,
        command=np.array([r[2] for r in rows]).reshape(-1, len(names)),
        truth=np.array([r[3] for r in rows]).reshape(-1, len(names)),
        truth_t=np.array([r[4] - t0 for r in rows]),
        target=target,
        verdict=verdict,
        final=np.array(final.positions),
        settling_s=settling,
        joint_map=jmap,
    )
