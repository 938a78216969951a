"""Synthetic tracks for the speed benchmarks (bench.structure's speed section, bench.scaling) and the floor that
learning is measured against; imports nothing of the simulator or the tracker, so a process timing learning on
them holds no more than learning needs."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from shared.tracks import Tracks3D


def synthetic_tracks(n: int, frames: int, bodies: int, rng: np.random.Generator) -> Tracks3D:
    """A serial chain of revolute joints seen with 2 mm noise and 10% dropouts."""
    label = rng.integers(0, bodies, n)
    pts0 = rng.uniform(-0.3, 0.3, (n, 3)) + np.c_[np.zeros(n), np.zeros(n), 0.3 * label]
    t = np.linspace(0, 1, frames)
    T = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
    out = np.empty((frames, n, 3))
    poses = [T.copy()]
    for b in range(1, bodies):
        axis = np.array([0.0, 1.0, 0.0]) if b % 2 else np.array([0.0, 0.0, 1.0])
        c = np.array([0.0, 0.0, 0.3 * b - 0.15])
        M = np.broadcast_to(np.eye(4), (frames, 4, 4)).copy()
        R = Rotation.from_rotvec(np.outer(0.6 * np.sin(2 * np.pi * (0.5 + 0.2 * b) * t), axis)).as_matrix()
        M[:, :3, :3], M[:, :3, 3] = R, c - R @ c
        poses.append(poses[-1] @ M)
    for b in range(bodies):
        sel = label == b
        out[:, sel] = np.einsum("tij,nj->tni", poses[b][:, :3, :3], pts0[sel]) + poses[b][:, None, :3, 3]
    out += rng.normal(0, 0.002, out.shape)
    return Tracks3D.create(out.astype(np.float32), rng.random((frames, n)) > 0.1)


def median_mad_floor(tracks: Tracks3D, block: int = 20000) -> None:
    """The floor learning is measured against (issue 25): a plain one-core NaN-aware median and MAD over time of
    every pairwise distance, streamed over blocks of pairs (what the pairwise statistics must do at least). Each
    block is sorted over time (NaN sort last) and the middle of its valid entries read off."""
    P = np.ascontiguousarray(
        np.where(tracks.visible[..., None], tracks.points, np.nan).astype(np.float32).swapaxes(0, 1)
    )
    i, j = np.triu_indices(tracks.count, 1)
    for a in range(0, len(i), block):
        diff = P[i[a : a + block]] - P[j[a : a + block]]  # (K, T, 3): pair-major, each pair's frames together
        d = np.sqrt(np.einsum("ktc,ktc->kt", diff, diff))
        valid = np.isfinite(d).sum(1)
        med = _sorted_median(np.sort(d, axis=1), valid)
        _sorted_median(np.sort(np.abs(d - med[:, None]), axis=1), valid)


def _sorted_median(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Medians (K,) of the rows of ``x`` (K, T), each sorted with its ``valid`` (K,) finite entries first."""
    rows = np.arange(x.shape[0])
    lo, hi = np.maximum(valid - 1, 0) // 2, np.minimum(np.maximum(valid, 1) // 2, x.shape[1] - 1)
    return (x[rows, lo] + x[rows, hi]) / 2
