import numpy as np
import pytest

from services.structure.statistics import dissimilarity, pairwise_deviation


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
            if not screened or s[i, j] <= 8 * np.sqrt(2) * 1e-3:
                assert s[i, j] == pytest.approx(ref, rel=1e-5, abs=1e-7)
            else:
                assert s[i, j] > 8 * np.sqrt(2) * 1e-3 and ref > 2e-3  # screened pairs are clearly non-rigid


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


def test_blocks_in_parallel_are_right_on_numba_fallback_threading_layer(tmp_path, rng):
    """Several blocks of pairs run at once; numba's workqueue layer (what a machine without OpenMP or TBB gets)
    must not see two kernels launched together (it gave out-of-range statistics in a slim container)."""
    import os
    import subprocess
    import sys

    T, N = 30, 900  # several blocks of pairs
    P = rng.normal(size=(T, N, 3)).astype(np.float32)
    V = rng.random((T, N)) > 0.2
    np.savez(tmp_path / "in.npz", P=P, V=V)
    code = (
        "import numpy as np, numba, sys; from services.structure.statistics import pairwise_deviation as pd;"
        f"a = np.load({str(tmp_path / 'in.npz')!r}); s, n = pd(a['P'], a['V'], np.full({N}, 1e-3));"
        f"np.save({str(tmp_path / 's.npy')!r}, s); print(numba.threading_layer())"
    )
    env = {**os.environ, "NUMBA_THREADING_LAYER": "workqueue", "NUMBA_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "workqueue", out.stderr[-2000:]
    s = np.load(tmp_path / "s.npy")
    for i, j in rng.integers(0, N, (300, 2)):
        if i != j:
            ref, _ = reference_deviation(P, V, i, j)
            screened = s[i, j] > 8 * np.sqrt(2) * 1e-3 and ref > 2e-3  # clearly non-rigid, kept approximate
            assert screened or s[i, j] == pytest.approx(ref, rel=1e-5)
