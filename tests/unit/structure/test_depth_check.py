"""The depth check against a scene of known motion: a plate sliding in front of a wall, a narrow bar on it sliding
along the plate. With the plate's body alone the bar is a region no body explains, where the bar is; with the
bar's body too, or where nothing moves, no region. A learned model checked says each region, and views that do
not fit its tracks are refused."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.structure import depth_check as dc
from services.structure.joints import Body
from services.structure.learn import learn
from services.structure.rigid import BodyPoses
from shared.geometry import intrinsics_from_fovy
from shared.rig import Camera
from shared.tracks import Tracks3D, depth_check_frames
from tests.unit.structure.synthetic import Joint, chain

W, H, FRAMES = 320, 240, 40
WALL, PLATE_Z, BAR_Z = 2.0, 1.0, 0.97
PLATE = (-0.20, 0.12, -0.10, 0.10)  # x0, x1, y0, y1 metres (camera frame = world)
BAR = (0.15, 0.19, -0.08, 0.08)  # 4 cm wide: its slide of up to 4 cm carries it off where the plate would
CAMERA = Camera.create("cam", W, H, intrinsics_from_fovy(np.radians(45.0), W, H), np.eye(4))


def _offsets(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plate's and the bar's x offsets (metres) in frames ``k``."""
    s = 2 * np.pi * k / FRAMES
    plate = 0.05 * np.sin(s)
    return plate, plate + 0.04 * np.sin(2 * s + 0.5) - 0.04 * np.sin(0.5)


def _render(plate_x: float, bar_x: float) -> np.ndarray:
    """Depth (H, W): the wall, the plate and the bar in front of it, fronto-parallel rectangles."""
    depth = np.full((H, W), WALL, np.float32)
    for (x0, x1, y0, y1), z, dx in ((PLATE, PLATE_Z, plate_x), (BAR, BAR_Z, bar_x)):
        K = CAMERA.K
        u0, u1 = K[0, 0] * (x0 + dx) / z + K[0, 2], K[0, 0] * (x1 + dx) / z + K[0, 2]
        v0, v1 = K[1, 1] * y0 / z + K[1, 2], K[1, 1] * y1 / z + K[1, 2]
        depth[int(np.ceil(v0)) : int(v1) + 1, int(np.ceil(u0)) : int(u1) + 1] = z
    return depth


def _body(x: np.ndarray, z: float) -> Body:
    """A body translated along x by ``x`` (FRAMES,), its keypoints on its rectangle at depth ``z``."""
    t = np.zeros((FRAMES, 3))
    t[:, 0] = x
    eye = np.broadcast_to(np.eye(3), (FRAMES, 3, 3)).copy()
    X = np.array([[0.0, 0.0, z], [0.05, 0.0, z], [0.0, 0.05, z], [0.05, 0.05, z]])
    return Body(X, BodyPoses(eye, t, np.ones(FRAMES, bool), np.zeros(FRAMES), np.ones((FRAMES, len(X)), bool)))


@pytest.fixture(scope="module")
def views() -> dc.DepthViews:
    frames = depth_check_frames(FRAMES)
    plate, bar = _offsets(np.arange(FRAMES))
    depth = np.stack([_render(plate[k], bar[k]) for k in frames])
    return dc.DepthViews((CAMERA,), _render(plate[0], bar[0])[None], frames, depth[None])


def test_a_sliding_bar_without_a_body_is_a_region_where_the_bar_is(views):
    plate, _ = _offsets(np.arange(FRAMES))
    regions = dc.unexplained(views, [_body(plate, PLATE_Z)])

    assert len(regions) == 1, regions
    r = regions[0]
    bar_area = (BAR[1] - BAR[0]) * (BAR[3] - BAR[2]) * 1e6
    assert 0.4 * bar_area < r.area_mm2 < 1.05 * bar_area, (r.area_mm2, bar_area)
    assert BAR[0] < r.centre[0] < BAR[1] and BAR[2] < r.centre[1] < BAR[3], r.centre
    assert abs(r.centre[2] - BAR_Z) < 0.01
    assert r.camera == "cam" and r.body in (-1, 0) and 0.25 < r.seen_through <= 1.0


def test_with_the_bars_body_or_no_motion_nothing_is_left_unexplained(views):
    plate, bar = _offsets(np.arange(FRAMES))
    assert dc.unexplained(views, [_body(plate, PLATE_Z), _body(bar, BAR_Z)]) == []

    still = _render(0.0, 0.0)
    frames = depth_check_frames(FRAMES)
    quiet = dc.DepthViews((CAMERA,), still[None], frames, np.repeat(still[None, None], len(frames), 1))
    assert dc.unexplained(quiet, []) == []


def test_a_body_placed_astray_in_some_frames_leaves_nothing_unexplained_where_its_fit_says_so(views):
    # its keypoints' fit leaves 1 cm in four of the check frames, where its pose is 3 cm off: no missing link there
    plate, bar = _offsets(np.arange(FRAMES))
    astray = depth_check_frames(FRAMES)[[3, 5, 7, 9]]
    bar_body = _body(bar, BAR_Z)
    t = bar_body.poses.t.copy()
    t[astray, 0] += 0.03
    residual = np.full(FRAMES, 5e-4)
    misplaced = Body(bar_body.X, replace(bar_body.poses, t=t, residual=residual))
    assert len(dc.unexplained(views, [_body(plate, PLATE_Z), misplaced])) == 1  # the fit not saying so: a region

    residual[astray] = 0.01
    told = Body(bar_body.X, replace(bar_body.poses, t=t, residual=residual))
    assert dc.unexplained(views, [_body(plate, PLATE_Z), told]) == []
    assert not dc.sure_poses(told.poses)[astray].any() and dc.sure_poses(told.poses).sum() == FRAMES - 4


def test_the_tracks_that_start_on_a_region_are_counted(views):
    plate, _ = _offsets(np.arange(FRAMES))
    K = CAMERA.K
    on_bar = [K[0, 0] * 0.17 / BAR_Z + K[0, 2], K[1, 2]]
    on_plate = [K[0, 2], K[1, 2]]
    uv = np.array([on_bar, on_bar, on_plate])
    (r,) = dc.unexplained(views, [_body(plate, PLATE_Z)], uv, np.zeros(3, int), np.array([-1, 0, 0]))
    assert (r.tracks, r.unassigned) == (2, 1)


def test_depth_views_of_the_wrong_shape_are_refused():
    with pytest.raises(ValueError, match="do not fit 1 cameras and 2 frames"):
        dc.DepthViews.from_mm((CAMERA,), np.zeros((1, H, W), np.uint16), [1, 2], np.zeros((1, 3, H, W), np.uint16))


def test_checked_says_each_region_and_refuses_views_that_do_not_fit_the_tracks(views):
    m = chain([Joint("revolute", (0, 0, 1), (0, 0, 0.15))], frames=FRAMES)
    n = m.tracks.count
    tracks = Tracks3D.create(
        m.tracks.points, m.tracks.visible, np.zeros(n, int), np.zeros((FRAMES, n, 2)), None, ("cam",)
    )
    learned = learn(tracks)
    regions = dc.unexplained(views, learned.bodies)  # the plate and the bar: no body of this chain carries them
    said = [d for d in dc.checked(learned, tracks, views).diagnostics if d.kind == "unseen_surface"]
    assert regions and [d.evidence["area_mm2"] for d in said] == [r.area_mm2 for r in regions]

    elsewhere = Tracks3D.create(tracks.points, tracks.visible, tracks.camera, tracks.uv, None, ("other",))
    with pytest.raises(ValueError, match="miss some of the tracks' \\['other'\\]"):
        dc.checked(learned, elsewhere, views)
    late = replace(views, frames=views.frames + FRAMES)
    with pytest.raises(ValueError, match="outside the 40 learning frames"):
        dc.checked(learned, tracks, late)
