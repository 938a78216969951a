"""A dataset's cameras tracked at once give what each gives alone, fused in the rig's order; a camera whose depth
cannot be lifted is named."""

import numpy as np
import pytest

from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.tracker.interface import TrackerError
from services.tracker.klt import KltTracker
from services.tracker.pipeline import TrackConfig, track_camera, track_dataset
from shared.dataset import Dataset
from shared.geometry import intrinsics_from_fovy
from shared.rig import Camera


def test_cameras_tracked_at_once_give_the_tracks_of_one_at_a_time(tmp_path):
    config = SimConfig(trajectory="single:shoulder_lift", frames=16, width=192, height=144, seed=4)
    root = record(Simulation.prepare(config), tmp_path / "ds")
    dataset, done = Dataset.open(root), []
    alone = track_dataset(dataset, TrackConfig(points_per_camera=150), workers=1)
    together = track_dataset(dataset, TrackConfig(points_per_camera=150), workers=3, progress=lambda *a: done.append(a))

    assert done == [(1, 3), (2, 3), (3, 3)]
    for name in ("points", "visible", "uv", "camera", "descriptors"):
        assert np.array_equal(getattr(alone, name), getattr(together, name), equal_nan=True), name
    assert together.camera_ids == tuple(c.id for c in dataset.cameras)
    assert np.array_equal(np.unique(together.camera), [0, 1, 2]) and together.visible.mean() > 0.5


def test_a_camera_whose_depth_is_beyond_lifting_says_so():
    """A textured view seen from 8 m (beyond lifting's 6 m; a tower crane's fitted rig): no query can be lifted,
    and the error names the camera and what its depth was, not only that no keypoint was found."""

    rng = np.random.default_rng(0)
    rgb = np.repeat(rng.integers(0, 256, (1, 96, 128, 3), dtype=np.uint8), 3, 0)
    depth = np.full((3, 96, 128), 8.0, np.float32)
    camera = Camera.create("far", 128, 96, intrinsics_from_fovy(np.deg2rad(50), 128, 96), np.eye(4))
    with pytest.raises(TrackerError, match=r"camera far: .* median 8\.00 m, 0% within 0\.2-6 m"):
        track_camera(rgb, depth, camera, KltTracker(), TrackConfig())
