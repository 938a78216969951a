import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.structure.rigid import robust_poses
from shared.geometry import kabsch


def test_kabsch_matches_scipy_align_vectors(rng):
    X = rng.normal(size=(30, 3))
    rot = Rotation.random(random_state=3)
    Y = rot.apply(X) + [0.3, -1.0, 2.0] + rng.normal(0, 1e-3, X.shape)
    R, t = kabsch(X, Y)
    ref, _ = Rotation.align_vectors(Y - Y.mean(0), X - X.mean(0))
    np.testing.assert_allclose(R, ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(t, Y.mean(0) - R @ X.mean(0), atol=1e-9)


def test_kabsch_never_returns_a_reflection(rng):
    X = rng.normal(size=(20, 3))
    Y = X * [1, 1, -1]  # a mirror image: the best proper rotation, not the reflection
    R, _ = kabsch(X, Y)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_kabsch_is_batched_and_weighted(rng):
    X = rng.normal(size=(5, 12, 3))
    rots = Rotation.random(5, random_state=1)
    Y = np.stack([r.apply(x) for r, x in zip(rots, X, strict=True)])
    w = np.ones((5, 12))
    Y[:, 0] += 10.0  # a gross outlier, weighted out
    w[:, 0] = 0
    R, _ = kabsch(X, Y, w)
    np.testing.assert_allclose(R, rots.as_matrix(), atol=1e-9)


def test_robust_poses_drop_outlier_points(rng):
    X = rng.uniform(-0.2, 0.2, (40, 3))
    rots = Rotation.from_rotvec(np.outer(np.linspace(0, 0.8, 10), [0, 0, 1]))
    Y = np.stack([r.apply(X) for r in rots]) + rng.normal(0, 1e-3, (10, 40, 3))
    Y[:, :4] += rng.normal(0, 0.05, (10, 4, 3))  # four mismatched tracks
    poses = robust_poses(X, Y, np.ones((10, 40), bool), noise=1e-3)
    err = Rotation.from_matrix(poses.R) * rots.inv()
    assert np.degrees(err.magnitude()).max() < 0.3
    assert not poses.inliers[:, :4].any()


def test_collinear_points_give_no_pose():
    X = np.c_[np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)]
    poses = robust_poses(X, X[None].repeat(3, 0), np.ones((3, 5), bool), noise=1e-3)
    assert not poses.valid.any()


def test_a_keypoint_far_from_its_body_does_not_steer_its_poses(rng):
    """A hand of 40 keypoints within 5 cm turning 30 deg, and one keypoint of its cluster lifted 1.3 m away (a
    silhouette's background depth) that stops following it for a third of the frames: posed with the others it
    would turn the hand's poses by its lever; posed without, every frame is within a degree."""
    from services.structure.segment import pose_body
    from shared.tracks import Tracks3D

    frames, n = 60, 40
    X = np.vstack([rng.uniform(-0.05, 0.05, (n, 3)), [[1.3, 0.0, 0.0]]])
    R = Rotation.from_rotvec(np.outer(np.linspace(0, np.radians(30), frames), [0, 0, 1])).as_matrix()
    Y = np.einsum("kij,nj->kni", R, X) + rng.normal(0, 0.0005, (frames, n + 1, 3))
    Y[20:40, n] = Y[20, n]  # the far keypoint stays put for a third of the frames
    tracks = Tracks3D.create(Y.astype(np.float32), np.ones((frames, n + 1), bool))
    body, kept = pose_body(tracks, np.arange(n + 1), 0, 0.0005)
    assert n not in kept
    err = Rotation.from_matrix(np.einsum("kji,kjl->kil", R, body.poses.R)).magnitude()
    assert body.poses.valid.all() and np.degrees(err).max() < 1.0


def test_a_frame_whose_tracks_went_astray_together_has_no_pose(rng):
    """A small body of 12 keypoints turning 1 rad; in 3 of 40 its tracks all jump to scattered
    places 20-80 cm off (lost together, as the zoo gantry's tool's were): the robust scale follows them and keeps
    them as inliers, so a pose fitted there is garbage. Those frames get none; the others keep theirs."""
    frames, n = 40, 12
    X = rng.uniform(-0.03, 0.03, (n, 3))
    rots = Rotation.from_rotvec(np.outer(np.linspace(0, 1.0, frames), [0, 0, 1]))
    Y = np.stack([r.apply(X) for r in rots]) + rng.normal(0, 3e-4, (frames, n, 3))
    astray = [7, 19, 33]
    Y[astray] = rng.uniform(-0.8, 0.8, (len(astray), n, 3))
    poses = robust_poses(X, Y, np.ones((frames, n), bool), noise=3e-4)
    assert not poses.valid[astray].any()
    rest = np.setdiff1d(np.arange(frames), astray)
    assert poses.valid[rest].all()
    err = Rotation.from_matrix(poses.R[rest]) * rots[rest].inv()
    assert np.degrees(err.magnitude()).max() < 1.0
