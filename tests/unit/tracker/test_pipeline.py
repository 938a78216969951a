"""A dataset's cameras tracked at once give what each gives alone, fused in the rig's order."""

import numpy as np

from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.tracker.pipeline import TrackConfig, track_dataset
from shared.dataset import Dataset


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
