import numpy as np
import pytest

from services.tracker.interface import TrackerError
from services.tracker.lift import (
    LiftConfig,
    lift_camera,
    moving_query_mask,
    query_mask,
    sample_depth,
    smooth_depth_mask,
)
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
    d = sample_depth(depth, np.array([[10.0, 20.0], [31.6, 20.0], [32.2, 20.0], [50.0, 20.0]]), LiftConfig())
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
    d = sample_depth(depth, np.array([[15.0, 15.0], [45.0, 35.0], [30.0, 30.0]]), LiftConfig(d_max=6.0))
    assert np.isnan(d[:2]).all() and d[2] == pytest.approx(2.0)


def test_depth_sampling_checks_smoothness_as_the_image_mask_does(rng):
    """The local windows give what the whole-image mask gives, image borders, holes and steps included."""
    depth = (1.0 + rng.random((40, 50)) * 0.02).astype(np.float32)
    depth[5:15, 20:35] = 1.5  # a step
    depth[25:30, 5:12] = np.nan  # a hole
    depth[:, 45:] = 7.0  # out of range at the right border
    config = LiftConfig()
    smooth = smooth_depth_mask(depth, config)
    uv = np.c_[rng.uniform(-1, 51, 4000), rng.uniform(-1, 41, 4000)]
    u0, v0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (u0 >= 0) & (v0 >= 0) & (u0 < 49) & (v0 < 39)
    got = sample_depth(depth, uv, config)
    assert np.isnan(got[~inside]).all()
    uc, vc = u0[inside], v0[inside]
    cell_smooth = smooth[vc, uc] & smooth[vc, uc + 1] & smooth[vc + 1, uc] & smooth[vc + 1, uc + 1]
    np.testing.assert_array_equal(np.isfinite(got[inside]), cell_smooth)
    fu, fv = uv[inside, 0] - uc, uv[inside, 1] - vc
    bilinear = (
        depth[vc, uc] * (1 - fu) * (1 - fv)
        + depth[vc, uc + 1] * fu * (1 - fv)
        + depth[vc + 1, uc] * (1 - fu) * fv
        + depth[vc + 1, uc + 1] * fu * fv
    )
    # the surface's plane, not its cell's four pixels: within the 2 cm of texture noise of the bilinear value
    assert np.abs(got[inside][cell_smooth] - bilinear[cell_smooth]).max() < 0.02
    assert 0.2 < cell_smooth.mean() < 0.95  # both kinds are there


def test_depth_is_the_surface_plane_averaged_over_the_window(rng):
    """Per-pixel sensor noise (5 mm, quantised to 1 mm) on a tilted plane: the fitted plane is several times
    nearer the truth than the bilinear value of the cell, and exact without noise."""
    v, u = np.mgrid[0:60, 0:80].astype(np.float64)
    truth = 2.0 + 0.004 * u - 0.002 * v
    noisy = (np.round((truth + rng.normal(0, 0.005, truth.shape)) * 1000) / 1000).astype(np.float32)
    uv = np.c_[rng.uniform(5, 74, 500), rng.uniform(5, 54, 500)]
    exact = 2.0 + 0.004 * uv[:, 0] - 0.002 * uv[:, 1]
    np.testing.assert_allclose(sample_depth(truth.astype(np.float32), uv, LiftConfig()), exact, atol=1e-5)
    got = sample_depth(noisy, uv, LiftConfig())
    u0, v0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    fu, fv = uv[:, 0] - u0, uv[:, 1] - v0
    bilinear = (
        noisy[v0, u0] * (1 - fu) * (1 - fv)
        + noisy[v0, u0 + 1] * fu * (1 - fv)
        + noisy[v0 + 1, u0] * (1 - fu) * fv
        + noisy[v0 + 1, u0 + 1] * fu * fv
    )
    plane_rms = np.sqrt(np.mean((got - exact) ** 2))
    assert plane_rms < 0.0015 and plane_rms < np.sqrt(np.mean((bilinear - exact) ** 2)) / 2.5


def test_depth_plane_keeps_to_the_cells_surface():
    """A step of 3 cm, under the silhouette threshold, beside the cell: the other surface's pixels in the
    window are left out of the plane."""
    depth = np.full((30, 40), 0.30, np.float32)
    depth[:, 22:] = 0.27
    d = sample_depth(depth, np.array([[19.5, 15.0], [24.5, 15.0]]), LiftConfig())
    np.testing.assert_allclose(d, [0.30, 0.27], atol=1e-6)


def test_rgb_and_depth_of_different_sizes_are_refused():
    cam = _camera()
    with pytest.raises(TrackerError, match="differ"):
        track_camera(np.zeros((3, 48, 64, 3), np.uint8), np.zeros((3, 40, 64), np.float32), cam, None, TrackConfig())  # type: ignore[arg-type]


def test_a_surface_too_thin_for_the_query_window_still_gets_query_pixels():
    """A rod 8 px wide in front of the floor: the 9 px window fits nowhere on it, the thin margin does; a wide
    surface keeps the wide margin."""
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:, 20:28] = 1.0  # the rod, columns 20-27
    mask = query_mask(depth, LiftConfig(query_margin=9, thin_margin=3))
    assert mask[24, 22:26].any() and not mask[24, 20] and not mask[24, 27]  # its middle, off its silhouettes
    assert not mask[24, 14:20].any() and mask[24, 10]  # the floor beside it: the wide margin
    wide_only = query_mask(depth, LiftConfig(query_margin=9, thin_margin=9))
    assert not wide_only[:, 20:28].any()


def test_sampling_depth_where_nothing_is_sampled_gives_nothing():
    depth = _step_depth()
    assert sample_depth(depth, np.zeros((0, 2), np.float32), LiftConfig()).shape == (0,)
    assert np.isnan(sample_depth(depth, np.array([[np.nan, 3.0], [500.0, 3.0], [31.8, 20.0]]), LiftConfig())).all()


def test_a_small_link_beside_its_parent_at_one_depth_gets_moving_query_pixels():
    """A hook 12 px tall hanging from its hoist, both at one depth in front of the floor: the query window fits
    on the hook only where it reaches into the hoist, and the thin exception does not apply (the hoist is at its
    depth); a moving link's queries may lie there all the same, off the silhouettes."""
    depth = np.full((64, 64), 2.0, np.float32)
    depth[10:30, 10:54] = 1.0  # the hoist
    depth[30:42, 24:40] = 1.0  # the hook below it
    config = LiftConfig(query_margin=9, thin_margin=3)
    hook = np.zeros(depth.shape, bool)
    hook[30:42, 24:40] = True
    moving = moving_query_mask(depth, config)
    assert (moving & hook).sum() >= 3 * (query_mask(depth, config) & hook).sum() > 0  # 90 and 24 pixels
    assert moving[36, 28:36].all() and not moving[36, 24:26].any() and not moving[40:42, 30].any()  # off its edges


def test_depth_on_a_one_pixel_rod_before_a_near_surface_is_its_own():
    """A rod one pixel wide 2 cm in front of a wall (no depth discontinuity by the edge test, but off the cell's
    surface band): the pixels of the window on the rod's surface lie on one line, and a plane through them is not
    defined (it raised numpy's "Singular matrix" and ended the tracker's run); the depth is the rod's."""
    depth = np.full((40, 40), 1.02, np.float32)
    depth[:, 20] = 1.0
    d = sample_depth(depth, np.array([[20.0, 15.5], [20.0, 22.25]]), LiftConfig())
    np.testing.assert_allclose(d, 1.0, atol=1e-6)
