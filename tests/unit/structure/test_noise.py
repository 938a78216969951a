import numpy as np
import pytest

from services.structure.noise import NoiseModel, from_jitter, from_static_frames
from shared.tracks import Tracks3D


def test_pair_sigma_projects_both_covariances_on_the_pair_direction(rng):
    A = rng.normal(size=(12, 3, 3)) * 1e-3
    cov = A @ np.swapaxes(A, 1, 2)
    p = rng.normal(size=(12, 3))
    model = NoiseModel(cov, 10, "test")
    i, j = np.array([0, 3, 11]), np.array([1, 7, 2])
    s, s_swapped = model.pair_sigma(p, i, j), model.pair_sigma(p, j, i)
    for k in range(3):
        u = (p[j[k]] - p[i[k]]) / np.linalg.norm(p[j[k]] - p[i[k]])
        assert s[k] == pytest.approx(np.sqrt(u @ cov[i[k]] @ u + u @ cov[j[k]] @ u), rel=1e-6)
    np.testing.assert_allclose(s, s_swapped)
    assert (s <= np.sqrt(model.sigma_max[i] ** 2 + model.sigma_max[j] ** 2) + 1e-12).all()


def test_depth_like_noise_along_one_axis_is_seen_as_such(rng):
    T, N = 200, 20
    base = rng.normal(size=(N, 3))
    noise = rng.normal(size=(T, N, 3)) * [0.001, 0.001, 0.006]  # like depth noise along the ray
    tracks = Tracks3D.create((base + noise).astype(np.float32), np.ones((T, N), bool))
    for model in (from_jitter(tracks), from_static_frames(tracks, T)):
        sd = np.sqrt(np.median(np.diagonal(model.cov, axis1=1, axis2=2), axis=0))
        assert sd[2] == pytest.approx(0.006, rel=0.25)
        assert sd[0] == pytest.approx(0.001, rel=0.35)


def test_the_larger_noise_wins(rng):
    a = NoiseModel(np.eye(3)[None].repeat(2, 0) * [[[1.0]], [[4.0]]], 40, "static")
    b = NoiseModel(np.eye(3)[None].repeat(2, 0) * 2.0, 100, "jitter")
    c = a.at_least(b)
    np.testing.assert_allclose(np.diagonal(c.cov, axis1=1, axis2=2)[:, 0], [2.0, 4.0])


def test_too_few_static_frames_is_an_error():
    tracks = Tracks3D.create(np.zeros((10, 4, 3), np.float32), np.ones((10, 4), bool))
    with pytest.raises(ValueError, match="too few"):
        from_static_frames(tracks, 3)
