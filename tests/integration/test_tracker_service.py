"""The tracker service on a real Zenoh session (a router on 127.0.0.1): a run whose first motion frame was lost on
the way (frames travel with drop-on-congestion) keeps its reference frame, and so the joints' zeros, at the pose
the motion starts from. The tracker serves a named mechanism (``TRACKER_MECHANISM``): its frames and tracks are on
that mechanism's keys, and nothing reaches the default mechanism's."""

import queue

import numpy as np
import pytest

from services.sim.simulator import SimConfig, Simulation
from services.tracker.service import TrackerService
from services.tracker.settings import TrackerSettings
from shared import codec, topics
from shared.bus import BusSettings, open_session
from shared.messages import FrameSet, TrackSet
from shared.service import Stop
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STATIC = 3


def test_a_lost_first_motion_frame_does_not_move_the_reference(tmp_path):
    sim = Simulation.prepare(SimConfig(trajectory="single:shoulder_lift", frames=10, width=320, height=240))
    qpos = np.concatenate([np.repeat(sim.qpos[:1], STATIC, 0), sim.qpos])
    frames = [f for f in sim.frames(qpos) if f.index != STATIC]  # the first motion frame never arrives
    cameras = [c.to_info() for c in sim.cameras]
    bus = BusSettings(mode="router", connect=[], listen=[f"tcp/127.0.0.1:{free_port()}"])
    got: queue.Queue = queue.Queue()
    stop = Stop()
    keys = topics.mechanism_keys("crane")
    default_tracks: queue.Queue = queue.Queue()
    with open_session(bus) as session:
        sub = session.declare_subscriber(keys.tracks, lambda s: got.put(codec.decode(s.payload.to_bytes(), TrackSet)))
        other = session.declare_subscriber(topics.TRACKS, lambda s: default_tracks.put(s))
        settings = TrackerSettings(work_dir=tmp_path, points_per_camera=200, mechanism="crane")
        service = TrackerService(session, settings, stop)
        session.declare_publisher(topics.SIM_FRAMES).put(b"not for the crane")  # the default's: never read
        frames_pub = session.declare_publisher(keys.sim_frames)
        for f in frames:
            segment = "static" if f.index < STATIC else "motion"
            last = f.index == len(qpos) - 1
            msg = FrameSet("run", f.index, len(qpos), f.index / 30, segment, last, cameras, f.rgb, f.depth_mm)
            frames_pub.put(codec.encode(msg))
        tracks = got.get(timeout=120)
        stop.set()
        service.close()
        sub.undeclare()
        other.undeclare()
    assert default_tracks.empty() and not service.rejections.counts()
    # the reference is the last static frame (the rest pose), not the motion frame after the lost one
    assert tracks.static_frames == STATIC - 1
    np.testing.assert_array_equal(tracks.reference_rgb, frames[STATIC - 1].rgb)
    assert tracks.points.shape[0] == len(frames)
