import numpy as np
import pytest

from services.tracker.interface import TrackerError
from services.tracker.lift import LiftConfig, lift_camera, query_mask, sample_depth, smooth_depth_mask
from services.tracker.pipeline import TrackConfig, track_camera
from shared.geometry import intrinsics_from_fovy, look_at, pixel_to_world
from shared.rig import Camera


def _camera():
    K = intrinsics_from_fovy(1.0, 64, 48)
    return Camera.create("c", 64, 48, K, look_at([0, 0, 2.0], [0, 0, 0], up=(0, 1, 0)))


def _step_depth():
    d = np.full((48, 64), 2.0, np.float32)
    d[:, 32:] = 1.2  # a box in front: a silhouette at column 32
    return d


def test_silhouette_points_are_rejected():
    depth = _step_depth()
    smooth = smooth_depth_mask(depth, LiftConfig())
    d = sample_depth(depth, smooth, np.array([[10.0, 20.0], [31.6, 20.0], [32.2, 20.0], [50.0, 20.0]]))
    assert d[0] == pytest.approx(2.0) and d[3] == pytest.approx(1.2)
    assert np.isnan(d[1]) and np.isnan(d[2])


def test_queries_keep_their_patch_off_silhouettes_and_invalid_depth():
    depth = _step_depth()
    depth[:, 60:] = np.nan  # no depth at the right border
    config = LiftConfig(query_margin=9)
    mask = query_mask(depth, config)
    smooth = smooth_depth_mask(depth, config)
    # a column is kept where its 9-pixel window is all smooth depth: off the silhouette (columns 31, 32), the
    # missing depth (60 on) and the image border
    expected = {c for c in range(4, 60) if smooth[24, c - 4 : c + 5].all()}
    assert set(np.flatnonzero(mask[24])) == expected
    assert mask[24, 10] and mask[24, 45] and not mask[24, 29] and not mask[24, 35] and not mask[24, 57]
    assert not mask[:4].any() and not mask[-4:].any()  # nor past the image border


def test_lifting_back_projects_with_the_calibration_and_drops_jumps():
    cam = _camera()
    T = 5
    depth = np.repeat(_step_depth()[None], T, 0)
    uv = np.tile(np.array([[10.25, 20.5], [50.0, 20.0]], np.float32), (T, 1, 1))
    uv[3, 0] = [50.0, 20.0]  # in frame 3 track 0 is taken over by the box in front of it
    vis = np.ones((T, 2), bool)
    tracks = lift_camera(cam, uv, vis, depth, np.zeros((2, 32), np.uint8), LiftConfig())
    np.testing.assert_allclose(tracks.points[0, 0], pixel_to_world(cam.K, cam.T_world_cam, uv[0, 0], 2.0), atol=1e-5)
    assert tracks.visible[:, 1].all()
    assert not tracks.visible[3, 0] and tracks.visible[[0, 1, 2, 4], 0].all()


def test_invalid_and_out_of_range_depth_is_rejected():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[10:20, 10:20] = np.nan
    depth[30:40, 40:50] = 9.0
    smooth = smooth_depth_mask(depth, LiftConfig(d_max=6.0))
    d = sample_depth(depth, smooth, np.array([[15.0, 15.0], [45.0, 35.0], [30.0, 30.0]]))
    assert np.isnan(d[:2]).all() and d[2] == pytest.approx(2.0)


def test_rgb_and_depth_of_different_sizes_are_refused():
    cam = _camera()
    with pytest.raises(TrackerError, match="differ"):
        track_camera(np.zeros((3, 48, 64, 3), np.uint8), np.zeros((3, 40, 64), np.float32), cam, None, TrackConfig())  # type: ignore[arg-type]
