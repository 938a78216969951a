import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared import geometry as g


def random_transform(rng):
    return g.make_transform(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(size=3))


def test_intrinsics_from_fovy_matches_pinhole_definition():
    K = g.intrinsics_from_fovy(np.deg2rad(45.0), 640, 480)
    assert K[1, 1] == pytest.approx(240.0 / np.tan(np.deg2rad(22.5)))
    assert K[0, 0] == K[1, 1]
    assert (K[0, 2], K[1, 2]) == (319.5, 239.5)


@pytest.mark.parametrize("fovy", [0.0, -1.0, np.pi])
def test_intrinsics_rejects_bad_fovy(fovy):
    with pytest.raises(ValueError, match="fovy"):
        g.intrinsics_from_fovy(fovy, 640, 480)


@pytest.mark.parametrize(
    ("K", "match"),
    [(np.eye(2), "3x3"), (np.diag([-1.0, 1.0, 1.0]), "positive"), (np.full((3, 3), np.nan), "non-finite")],
)
def test_check_intrinsics_names_the_problem(K, match):
    with pytest.raises(ValueError, match=match):
        g.check_intrinsics(K)


def test_project_unproject_round_trip(rng):
    K = g.intrinsics_from_fovy(1.0, 640, 480)
    p = rng.uniform([-1, -1, 0.5], [1, 1, 4], size=(100, 3))
    uv, z = g.project(K, p)
    np.testing.assert_allclose(z, p[:, 2])
    np.testing.assert_allclose(g.unproject(K, uv, z), p, atol=1e-12)


def test_project_marks_points_behind_the_camera():
    uv, _ = g.project(np.eye(3), [[0.0, 0.0, -1.0]])
    assert np.isnan(uv).all()


def test_pixel_world_round_trip_with_extrinsics(rng):
    K = g.intrinsics_from_fovy(0.8, 320, 240)
    T_world_cam = random_transform(rng)
    p_world = g.transform_points(T_world_cam, rng.uniform([-1, -1, 1], [1, 1, 3], size=(50, 3)))
    uv, z = g.world_to_pixel(K, T_world_cam, p_world)
    np.testing.assert_allclose(g.pixel_to_world(K, T_world_cam, uv, z), p_world, atol=1e-10)


def test_depth_to_world_of_a_plane_facing_the_camera():
    K = g.intrinsics_from_fovy(1.0, 64, 48)
    T_world_cam = g.look_at([0, 0, 2.0], [0, 0, 0], up=(0, 1, 0))
    depth = np.full((48, 64), 2.0)
    depth[0, 0] = 0.0
    pts = g.depth_to_world(K, T_world_cam, depth)
    assert np.isnan(pts[0, 0]).all()
    np.testing.assert_allclose(pts[1:, 1:, 2], 0.0, atol=1e-12)


def test_transform_composition_and_inverse_agree_with_scipy(rng):
    T_a_b, T_b_c = random_transform(rng), random_transform(rng)
    p_c = rng.normal(size=(10, 3))
    np.testing.assert_allclose(
        g.transform_points(T_a_b @ T_b_c, p_c), g.transform_points(T_a_b, g.transform_points(T_b_c, p_c))
    )
    np.testing.assert_allclose(g.invert_transform(T_a_b) @ T_a_b, np.eye(4), atol=1e-12)
    rot = Rotation.from_matrix(T_a_b[:3, :3])
    np.testing.assert_allclose(g.transform_points(T_a_b, p_c), rot.apply(p_c) + T_a_b[:3, 3])


def test_look_at_gives_opencv_axes():
    T = g.look_at([2.0, 0, 1.0], [0, 0, 1.0])
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [-1, 0, 0], atol=1e-12)  # +z forward, towards the target
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)  # +y down in the image = world -z
    uv, _ = g.world_to_pixel(g.intrinsics_from_fovy(1.0, 640, 480), T, [[0, 0, 1.5]])
    assert uv[0, 1] < 239.5  # a point above the optical axis is in the upper half of the image


def test_rotation_angle_matches_scipy(rng):
    rots = Rotation.random(20, random_state=7)
    np.testing.assert_allclose(g.rotation_angle(rots.as_matrix()), rots.magnitude(), atol=1e-7)


def test_angle_between_undirected():
    assert g.angle_between([1, 0, 0], [-1, 0, 0]) == pytest.approx(np.pi)
    assert g.angle_between([1, 0, 0], [-1, 0, 0], undirected=True) == pytest.approx(0.0)
