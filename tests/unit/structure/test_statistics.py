import numpy as np
import pytest
from scipy import stats

from services.structure import statistics
from services.structure.statistics import SCREEN, dissimilarity, rigidity


def reference_deviation(P, V, i, j):
    m = V[:, i] & V[:, j] & np.isfinite(P[:, i]).all(-1) & np.isfinite(P[:, j]).all(-1)
    d = np.linalg.norm(P[m, i] - P[m, j], axis=1)
    return 1.4826 * np.median(np.abs(d - np.median(d))), m.sum()


def constant(value):
    return lambda i, j: np.full(len(i), value)


def noisy_tracks(rng, frames, N, rigid=10):
    """Tracks of which the first ``rigid`` hold still up to 1 mm noise; a quarter of the observations unseen,
    a few of the seen ones NaN."""
    P = rng.normal(size=(frames, N, 3)).astype(np.float32)
    P[:, :rigid] = P[0, :rigid] + rng.normal(0, 1e-3, (frames, rigid, 3)).astype(np.float32)
    V = rng.random((frames, N)) > 0.25
    P[rng.random((frames, N)) < 0.03] = np.nan
    return P, V


@pytest.mark.parametrize("frames", [21, 40])  # odd and even
@pytest.mark.parametrize("screened", [False, True])
def test_q_is_the_f_test_of_the_median_mad(rng, frames, screened):
    """q of every pair is the F CDF of its NaN-aware median/MAD deviation (numpy) over the frames both are seen
    in; screened pairs are clearly non-rigid and saturated."""
    N, n_noise, s0 = 25, 30, 1.5e-3
    P, V = noisy_tracks(rng, frames, N)
    sigma = np.full(N, 1e-3) if screened else None
    r = rigidity(P, V, constant(s0), n_noise, sigma, min_frames=5, stride=2)
    body = 0
    for i in range(N):
        for j in range(N):
            if i == j:
                assert r.q[i, j] == 0.0 and not r.measured[i, j]
                continue
            ref, count = reference_deviation(P, V, i, j)
            assert r.measured[i, j] == (count >= 5)
            if count < 5:
                assert r.q[i, j] == 1.0
                continue
            q = stats.f.cdf((ref / s0) ** 2, count - 1, n_noise - 1)
            if screened and ref > SCREEN * np.sqrt(2) * 1e-3:
                assert q > 0.999 and r.q[i, j] > 0.999
            else:
                assert r.q[i, j] == pytest.approx(q, abs=2e-6)
                body += 0.01 < q < 0.99
    assert body >= 20  # the rigid group's pairs test the CDF's body, not only its tails


def test_tiles_do_not_change_q(rng, monkeypatch):
    """Tiles of a few pairs, cut anywhere in a row, give the very q and measured of one tile for all."""
    P, V = noisy_tracks(rng, 30, 60, rigid=20)
    sigma = np.full(60, 1e-3)
    whole = rigidity(P, V, constant(2e-3), 20, sigma)
    monkeypatch.setattr(statistics, "TILE_VALUES", 7 * 30 + 11)
    tiled = rigidity(P, V, constant(2e-3), 20, sigma)
    assert np.array_equal(whole.q, tiled.q) and np.array_equal(whole.measured, tiled.measured)
    assert np.array_equal(whole.q, whole.q.T)


def test_pairs_with_too_few_common_frames_are_unmeasured():
    P = np.zeros((12, 2, 3), np.float32)
    V = np.zeros((12, 2), bool)
    V[:6, 0] = True
    V[6:, 1] = True
    r = rigidity(P, V, constant(1e-3), 20, min_frames=3)
    assert r.q[0, 1] == r.q[1, 0] == 1.0 and r.q[0, 0] == 0.0
    assert not r.measured.any()


def test_q_separates_rigid_from_moving_pairs(rng):
    T, noise = 60, 1e-3
    base = rng.normal(size=(6, 3))
    P = np.repeat(base[None], T, 0) + rng.normal(0, noise, (T, 6, 3))
    P[:, 3:] += np.linspace(0, 0.1, T)[:, None, None] * [1, 0, 0]  # tracks 3..5 move away from 0..2
    P[:, 3:] += np.sin(np.linspace(0, 6, T))[:, None, None] * [0, 0.05, 0]
    V = np.ones((T, 6), bool)
    q = rigidity(P.astype(np.float32), V, constant(np.sqrt(2) * noise), 40).q
    assert q[:3, :3][~np.eye(3, dtype=bool)].max() < 0.99
    assert q[:3, 3:].min() > 0.999


def test_tiles_are_right_when_learnings_run_at_once(rng):
    """Tiles of pairs run in threads, and two learnings may run at once (the service and a CLI in one process):
    every statistic must still be the exact one (a parallel numba kernel on its fallback threading layer gave
    out-of-range statistics in a slim container when two threads launched it together)."""
    from concurrent.futures import ThreadPoolExecutor

    T, N, n_noise, s0 = 30, 900, 30, 1.5e-3  # a dozen tiles of pairs
    P = rng.normal(size=(T, N, 3)).astype(np.float32)
    P[:, :300] = P[0, :300] + rng.normal(0, 1e-3, (T, 300, 3)).astype(np.float32)
    V = rng.random((T, N)) > 0.2
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda _: rigidity(P, V, constant(s0), n_noise, np.full(N, 1e-3)), range(2)))
    assert np.array_equal(results[0].q, results[1].q)
    for i, j in rng.integers(0, N, (300, 2)):
        if i != j:
            ref, count = reference_deviation(P, V, i, j)
            q = stats.f.cdf((ref / s0) ** 2, count - 1, n_noise - 1)
            screened = ref > SCREEN * np.sqrt(2) * 1e-3  # clearly non-rigid, from the screened frames
            assert results[0].q[i, j] == pytest.approx(q, abs=1e-3 if screened else 2e-6)


@pytest.mark.parametrize("bounded", [False, True])
def test_q_is_the_f_cdf_up_to_saturation(rng, bounded):
    """q equals the F distribution's CDF for every pair; pairs set to 1 without it (saturated, or cleared by
    the per-track noise bound) are within 1e-6 of it."""
    N, n_noise = 60, 30
    s0 = rng.uniform(1e-3, 2e-3, (N, N))
    s0 = (s0 + s0.T) / 2
    ii, jj = np.triu_indices(N, 1)
    s = (s0[ii, jj] * rng.choice([0.5, 1.0, 1.3, 2.0, 5.0], len(ii))).astype(np.float32)
    n = rng.integers(2, 200, len(ii)).astype(np.int32)
    sigma_max = np.full(N, 2e-3 / np.sqrt(2)) if bounded else None  # sqrt(2 sigma_max^2) >= every s0
    q = dissimilarity(s, n, ii, jj, lambda i, j: s0[i, j], n_noise, sigma_max)
    ref = stats.f.cdf(np.square(s / s0[ii, jj]), n - 1, n_noise - 1)
    assert np.abs(q - ref).max() < 2e-6
    assert ((q > 0.01) & (q < 0.99)).mean() > 0.1  # the test covers the CDF's body, not only its tails
