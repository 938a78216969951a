import numpy as np
import pytest

from services.structure.statistics import SCREEN, dissimilarity, pairwise_deviation


def reference_deviation(P, V, i, j):
    m = V[:, i] & V[:, j]
    d = np.linalg.norm(P[m, i] - P[m, j], axis=1)
    return 1.4826 * np.median(np.abs(d - np.median(d))), m.sum()


@pytest.mark.parametrize("frames", [21, 40])  # odd and even
@pytest.mark.parametrize("screened", [False, True])
def test_streaming_median_mad_equals_numpy(rng, frames, screened):
    N = 25
    P = rng.normal(size=(frames, N, 3)).astype(np.float32)
    P[:, :10] = P[0, :10] + rng.normal(0, 1e-3, (frames, 10, 3)).astype(np.float32)  # a rigid-ish group
    V = rng.random((frames, N)) > 0.25
    sigma = np.full(N, 1e-3) if screened else None
    s, n = pairwise_deviation(P, V, sigma, min_frames=5, stride=2)
    for i in range(N):
        for j in range(N):
            if i == j:
                assert np.isnan(s[i, j])
                continue
            ref, count = reference_deviation(P, V, i, j)
            assert n[i, j] == count
            if not screened or s[i, j] <= SCREEN * np.sqrt(2) * 1e-3:
                assert s[i, j] == pytest.approx(ref, rel=1e-5, abs=1e-7)
            else:
                assert s[i, j] > SCREEN * np.sqrt(2) * 1e-3 and ref > 2e-3  # screened pairs are clearly non-rigid


def test_pairs_with_too_few_common_frames_are_unmeasured():
    P = np.zeros((12, 2, 3), np.float32)
    V = np.zeros((12, 2), bool)
    V[:6, 0] = True
    V[6:, 1] = True
    s, n = pairwise_deviation(P, V, min_frames=3)
    assert n[0, 1] == 0 and np.isnan(s[0, 1])
    q = dissimilarity(s, n, np.full((2, 2), 1e-3, np.float32), 20)
    assert q[0, 1] == 1.0 and q[0, 0] == 0.0


def test_q_separates_rigid_from_moving_pairs(rng):
    T, noise = 60, 1e-3
    base = rng.normal(size=(6, 3))
    P = np.repeat(base[None], T, 0) + rng.normal(0, noise, (T, 6, 3))
    P[:, 3:] += np.linspace(0, 0.1, T)[:, None, None] * [1, 0, 0]  # tracks 3..5 move away from 0..2
    P[:, 3:] += np.sin(np.linspace(0, 6, T))[:, None, None] * [0, 0.05, 0]
    V = np.ones((T, 6), bool)
    s, n = pairwise_deviation(P.astype(np.float32), V)
    q = dissimilarity(s, n, np.full((6, 6), np.sqrt(2) * noise, np.float32), 40)
    assert q[:3, :3][~np.eye(3, dtype=bool)].max() < 0.99
    assert q[:3, 3:].min() > 0.999


def test_blocks_are_right_when_learnings_run_at_once(rng):
    """Blocks of pairs run in threads, and two learnings may run at once (the service and a CLI in one process):
    every statistic must still be the exact one (a parallel numba kernel on its fallback threading layer gave
    out-of-range statistics in a slim container when two threads launched it together)."""
    from concurrent.futures import ThreadPoolExecutor

    T, N = 30, 900  # several blocks of pairs
    P = rng.normal(size=(T, N, 3)).astype(np.float32)
    V = rng.random((T, N)) > 0.2
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda _: pairwise_deviation(P, V, np.full(N, 1e-3)), range(2)))
    for s, _ in results:
        for i, j in rng.integers(0, N, (300, 2)):
            if i != j:
                ref, _ = reference_deviation(P, V, i, j)
                screened = s[i, j] > SCREEN * np.sqrt(2) * 1e-3 and ref > 2e-3  # clearly non-rigid, kept approximate
                assert screened or s[i, j] == pytest.approx(ref, rel=1e-5)


@pytest.mark.parametrize("bounded", [False, True])
def test_q_is_the_f_cdf_up_to_saturation(rng, bounded):
    """q equals the F distribution's CDF for every pair; pairs set to 1 without it (saturated, or cleared by
    the per-track noise bound) are within 1e-6 of it."""
    from scipy import stats

    N, n_noise = 60, 30
    s0 = rng.uniform(1e-3, 2e-3, (N, N))
    s0 = (s0 + s0.T) / 2
    s = (s0 * rng.choice([0.5, 1.0, 1.3, 2.0, 5.0], (N, N))).astype(np.float32)
    s = np.triu(s, 1) + np.triu(s, 1).T
    n = rng.integers(2, 200, (N, N)).astype(np.int32)
    n = np.triu(n, 1) + np.triu(n, 1).T
    sigma_max = np.full(N, 2e-3 / np.sqrt(2)) if bounded else None  # sqrt(2 sigma_max^2) >= every s0
    q = dissimilarity(s, n, s0, n_noise, sigma_max)
    ref = stats.f.cdf(np.square(s / s0), n - 1, n_noise - 1)
    off = ~np.eye(N, dtype=bool)
    assert np.abs(q - ref)[off].max() < 2e-6
    assert ((q > 0.01) & (q < 0.99))[off].mean() > 0.1  # the test covers the CDF's body, not only its tails
