"""The sim service's live mode (``SIM_LIVE``): a worker renders the mechanism at ``SIM_FPS`` as it moves
(:class:`~services.sim.live.Mechanism`) and publishes one ``FrameSet`` per timestep on ``obik/sim/live``, the
simulator's joints riding beside (``FrameSet.truth``); a queryable on ``obik/sim/command`` takes
``JointCommand``s and answers a ``SimState``, or refuses the command saying why (nothing moves then).

Frames go out with drop-on-congestion and are never queued here: a frame set that cannot be rendered by its
time is skipped, not caught up on (the mechanism moves in wall-clock time either way).

While a learning run is under way in the stack (from its first status on ``obik/run/status/**`` until it is
finished, or ``LEARNING_QUIET_S`` without news of it), live rendering pauses: on a machine of a few cores the
live frames would take the CPU the run's recording, tracking and learning need (a compose stack's learning run
did not finish in 400 s beside a live simulator at 2 frame sets/s). Commands are still taken meanwhile.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import zenoh

from services.sim.live import CommandRefused, Mechanism, Speeds, check_command
from services.sim.settings import SimSettings
from services.sim.simulator import SimConfig, Simulation
from shared import codec
from shared.messages import FrameSet, JointCommand, RunStatus, SimJoints, SimState
from shared.runs import run_finished
from shared.service import Stop, guarded, spawn

log = logging.getLogger(__name__)

LIVE_RUN = "live"
RATE_LOG_S = 30.0  # how often the reached rate is logged
LEARNING_QUIET_S = 120.0  # a learning run not heard of for this long is taken as over (its services died)


class LearningRuns:
    """The learning runs under way in the stack, from their statuses (thread-safe)."""

    def __init__(self, quiet_s: float = LEARNING_QUIET_S) -> None:
        self._heard: dict[str, float] = {}  # run id -> when last heard of (monotonic seconds)
        self._quiet_s = quiet_s
        self._lock = threading.Lock()

    def take(self, status: RunStatus, now: float) -> None:
        with self._lock:
            if run_finished(status):
                self._heard.pop(status.run_id, None)
            else:
                self._heard[status.run_id] = now

    def active(self, now: float) -> bool:
        with self._lock:
            self._heard = {r: t for r, t in self._heard.items() if now - t < self._quiet_s}
            return bool(self._heard)


class LiveSim:
    def __init__(self, session: zenoh.Session, settings: SimSettings, stop: Stop) -> None:
        self.settings = settings
        self._stop = stop
        keys = settings.keys
        self._frames = session.declare_publisher(keys.sim_live, congestion_control=zenoh.CongestionControl.DROP)
        self._lock = threading.Lock()
        self._mechanism: Mechanism | None = None  # set once the worker has prepared the scene
        self._commands = session.declare_queryable(keys.sim_command, guarded(self._on_command))
        self.learning = LearningRuns()
        self._statuses = session.declare_subscriber(keys.run_status_all, guarded(self._on_status))
        self._worker = spawn("sim-live", self._run, stop)

    def _on_status(self, sample: zenoh.Sample) -> None:
        self.learning.take(codec.decode(sample.payload.to_bytes(), RunStatus), time.monotonic())

    def config(self) -> SimConfig:
        return self.settings.sim_config(
            trajectory=self.settings.live_trajectory or "multisine", frames=self.settings.live_frames
        )

    def _on_command(self, query: zenoh.Query) -> None:
        try:
            command = codec.decode(query.payload.to_bytes() if query.payload else b"", JointCommand)
        except codec.CodecError as exc:
            query.reply_err(f"command refused: {exc}")
            return
        with self._lock:
            mechanism = self._mechanism
            if mechanism is None:
                query.reply_err("command refused: the live simulator is still preparing its scene")
                return
            try:
                mechanism.command(check_command(command.positions, mechanism.joints))
            except CommandRefused as exc:
                log.info("refused a command: %s", exc)
                query.reply_err(f"command refused: {exc}")
                return
            state = sim_state(mechanism)
        query.reply(query.key_expr, codec.encode(state))

    def _run(self) -> None:
        s = self.settings
        sim = Simulation.prepare(self.config())
        trajectory = sim.qpos if s.live_trajectory else None
        mechanism = Mechanism(sim.scene, trajectory, s.fps, Speeds(s.live_speed_rad_s, s.live_speed_m_s))
        with self._lock:
            self._mechanism = mechanism
        cameras = [c.to_info() for c in sim.cameras]
        names, types = [j.name for j in sim.scene.joints], [j.type for j in sim.scene.joints]
        rng = np.random.default_rng([0, 7])
        renderer = sim.renderer()
        period = 1.0 / s.fps
        log.info("live: %d cameras at %dx%d, up to %.1f frame sets/s", len(cameras), s.width, s.height, s.fps)
        try:
            seq, counted, since = 0, 0, time.monotonic()
            last = due = time.monotonic()
            paused = False
            while not self._stop.is_set():
                if (wait := due - time.monotonic()) > 0:
                    self._stop.wait(wait)
                    continue
                if self.learning.active(time.monotonic()) != paused:
                    paused = not paused
                    log.info("live: %s", "paused while a learning run is under way" if paused else "resumed")
                now, stamp = time.monotonic(), time.time()
                with self._lock:  # paused too: the mechanism goes on in wall-clock time, only unrendered
                    q = mechanism.advance(now - last)
                last = now
                if paused:
                    due = now + period
                    continue
                axes, anchors = sim.scene.joint_axes_world()
                frame = sim.render(renderer, seq, rng)
                msg = FrameSet(
                    run_id=LIVE_RUN,
                    seq=seq,
                    total=0,
                    stamp=stamp,
                    segment="motion",
                    last=False,
                    cameras=cameras,
                    rgb=frame.rgb,
                    depth_mm=frame.depth_mm,
                    truth=SimJoints(names, types, q, axes, anchors),
                )
                self._frames.put(codec.encode(msg))
                seq, counted = seq + 1, counted + 1
                due = max(due + period, time.monotonic())  # late: the next frame set now, none caught up on
                if (elapsed := time.monotonic() - since) >= RATE_LOG_S:
                    log.info("live: %.1f frame sets/s", counted / elapsed)
                    counted, since = 0, time.monotonic()
        finally:
            renderer.close()

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=10)
        self._commands.undeclare()
        self._statuses.undeclare()
        self._frames.undeclare()


def sim_state(mechanism: Mechanism) -> SimState:
    return SimState(
        names=[j.name for j in mechanism.joints],
        types=[j.type for j in mechanism.joints],
        positions=[float(v) for v in mechanism.positions],
        targets=[float(v) for v in mechanism.targets],
        ranges=[(float(lo), float(hi)) for lo, hi in zip(mechanism.lo, mechanism.hi, strict=True)],
        driven=mechanism.driven,
        mode=mechanism.mode,
        stamp=time.time(),
    )
