"""The oracle backend against the simulator's ground truth (renders: slow)."""

import numpy as np
import pytest

from services.sim.ground_truth import GroundTruth
from services.sim.recorder import record
from services.sim.simulator import SimConfig, Simulation
from services.tracker import metrics
from services.tracker.oracle import OracleConfig, OracleTracker
from shared.dataset import Dataset

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = record(
        Simulation.prepare(SimConfig(frames=12, width=160, height=120, depth_noise="none")),
        tmp_path_factory.mktemp("o") / "ds",
    )
    return Dataset.open(root), GroundTruth.load(root)


def test_oracle_without_noise_is_the_ground_truth(recording, rng):
    ds, gt = recording
    cam = ds.cameras[0]
    rgb, _ = ds.load_camera(cam.id, range(ds.frames))
    queries = rng.uniform([20, 20], [140, 100], (40, 2)).astype(np.float32)
    tracks = OracleTracker(gt, cam.id, range(ds.frames)).track(rgb, queries)
    truth = gt.point_tracks({cam.id: queries})[cam.id]
    np.testing.assert_array_equal(tracks.uv, truth.uv)
    np.testing.assert_array_equal(tracks.visible, truth.visible)
    m = metrics.tapvid(tracks.uv, tracks.visible, truth.uv, truth.visible, (cam.width, cam.height))
    assert m == {"delta_avg": 100.0, "AJ": 100.0, "OA": 100.0}


def test_oracle_degrades_on_purpose(recording, rng):
    ds, gt = recording
    cam = ds.cameras[0]
    rgb, _ = ds.load_camera(cam.id, range(ds.frames))
    queries = rng.uniform([20, 20], [140, 100], (60, 2)).astype(np.float32)
    truth = gt.point_tracks({cam.id: queries})[cam.id]
    config = OracleConfig(noise_px=0.5, mismatch_share=0.2, mismatch_frames=4, dropout=0.1, seed=1)
    tracks = OracleTracker(gt, cam.id, range(ds.frames), config).track(rgb, queries)
    err = np.linalg.norm(tracks.uv - truth.uv, axis=-1)
    assert 0.3 < np.median(err[truth.visible]) < 1.0
    assert (err > 5).any()  # mismatched segments
    assert tracks.visible.sum() < truth.visible.sum()
