"""Patch alignment against a track's reference patch: the kernel behind the tracker's re-anchoring.

Each track's reference patch (P x P, centred on the query in the reference frame) is compared with the current
image sampled on the same grid warped by the track's local affine motion ``A`` (2 x 2, from its neighbours):
Gauss-Newton on the translation of zero-mean, contrast-normalised patches, then the zero-mean NCC of the aligned
patches. One numba loop per track (bilinear samples with the border replicated, as ``cv2.remap`` does): about
2 ms for 250 tracks, half the vectorised numpy version, and the GIL is released for the cameras' threads. The
tracker's plain patches and patch NCCs come from the same sampler (exact bilinear samples, where ``cv2.remap``
rounds to uint8 and needs a grid built per call).
"""

from __future__ import annotations

import numba
import numpy as np

CONVERGED_PX = 0.01  # a Gauss-Newton step this small ends a track's alignment


@numba.njit(cache=True, nogil=True, inline="always")
def _bilinear(img: np.ndarray, x: float, y: float) -> float:
    H, W = img.shape
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    xa, xb = min(max(x0, 0), W - 1), min(max(x0 + 1, 0), W - 1)
    ya, yb = min(max(y0, 0), H - 1), min(max(y0 + 1, 0), H - 1)
    top = (1.0 - fx) * img[ya, xa] + fx * img[ya, xb]
    bottom = (1.0 - fx) * img[yb, xa] + fx * img[yb, xb]
    return (1.0 - fy) * top + fy * bottom


@numba.njit(cache=True, nogil=True)
def _sample(img: np.ndarray, cx: float, cy: float, A: np.ndarray, half: int, out: np.ndarray) -> None:
    """``out`` (S, S) = ``img`` at ``(cx, cy) + A (u, v)`` for u, v in -half..half."""
    for r in range(out.shape[0]):
        v = r - half
        for c in range(out.shape[1]):
            u = c - half
            out[r, c] = _bilinear(img, cx + A[0, 0] * u + A[0, 1] * v, cy + A[1, 0] * u + A[1, 1] * v)


@numba.njit(cache=True, nogil=True)
def anchor(
    img: np.ndarray, uv: np.ndarray, A: np.ndarray, reference: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (L, 2) of tracks at ``uv`` (L, 2) in ``img`` (H, W) aligned to their ``reference`` patches
    (L, P, P) sampled on grids warped by ``A`` (L, 2, 2) (steps of at most a pixel each, until one is below
    ``CONVERGED_PX``), and the NCC (L,) of the aligned patches."""
    L, P = reference.shape[0], reference.shape[1]
    half = P // 2
    n = P * P
    pos = uv.astype(np.float64).copy()
    score = np.empty(L)
    wide = np.empty((P + 2, P + 2))
    patch = np.empty((P, P))
    tmpl = np.empty((P, P))
    for k in range(L):
        tmpl[:] = reference[k]
        tmpl -= tmpl.sum() / n
        t2 = (tmpl * tmpl).sum()
        a, b, c, d = A[k, 0, 0], A[k, 0, 1], A[k, 1, 0], A[k, 1, 1]
        det = a * d - b * c
        if abs(det) < 1e-6:  # a degenerate warp (collinear neighbours): the grid's own axes
            det, a, b, c, d = 1.0, 1.0, 0.0, 0.0, 1.0
        i00, i01, i10, i11 = d / det, -b / det, -c / det, a / det  # A^-1; image gradient = A^-T grid gradient
        for _ in range(iterations):
            _sample(img, pos[k, 0], pos[k, 1], A[k], half + 1, wide)
            mean = 0.0
            for r in range(1, P + 1):
                for s in range(1, P + 1):
                    mean += wide[r, s]
            mean /= n
            p2 = 0.0
            for r in range(1, P + 1):
                for s in range(1, P + 1):
                    p2 += (wide[r, s] - mean) ** 2
            scale = np.sqrt(t2 / max(p2, 1e-6))
            h00 = h01 = h11 = b0 = b1 = 0.0
            for r in range(P):
                for s in range(P):
                    gu = 0.5 * (wide[r + 1, s + 2] - wide[r + 1, s])
                    gv = 0.5 * (wide[r + 2, s + 1] - wide[r, s + 1])
                    gx = scale * (i00 * gu + i10 * gv)
                    gy = scale * (i01 * gu + i11 * gv)
                    e = scale * (wide[r + 1, s + 1] - mean) - tmpl[r, s]
                    h00 += gx * gx
                    h01 += gx * gy
                    h11 += gy * gy
                    b0 -= gx * e
                    b1 -= gy * e
            h00 += 1e-3
            h11 += 1e-3
            hdet = h00 * h11 - h01 * h01
            if not hdet > 0.0:  # a flat patch, its gradients lost to rounding: no step
                break
            du = min(max((h11 * b0 - h01 * b1) / hdet, -1.0), 1.0)
            dv = min(max((h00 * b1 - h01 * b0) / hdet, -1.0), 1.0)
            pos[k, 0] += du
            pos[k, 1] += dv
            if du * du + dv * dv < CONVERGED_PX**2:
                break
        _sample(img, pos[k, 0], pos[k, 1], A[k], half, patch)
        patch -= patch.sum() / n
        score[k] = (tmpl * patch).sum() / (np.sqrt(t2 * (patch * patch).sum()) + 1e-6)
    return pos, score


@numba.njit(cache=True, nogil=True)
def patches(img: np.ndarray, pts: np.ndarray, size: int) -> np.ndarray:
    """Bilinear patches (N, size, size) float32 of ``img`` (H, W) centred on ``pts`` (N, 2) (``size`` odd)."""
    out = np.empty((len(pts), size, size), np.float32)
    patch = np.empty((size, size))
    eye = np.eye(2)
    for k in range(len(pts)):
        _sample(img, pts[k, 0], pts[k, 1], eye, size // 2, patch)
        out[k] = patch
    return out


@numba.njit(cache=True, nogil=True)
def ncc(a: np.ndarray, pa: np.ndarray, b: np.ndarray, pb: np.ndarray, size: int) -> np.ndarray:
    """Zero-mean NCC (N,) of the (size x size) patches of image ``a`` at ``pa`` (N, 2) and of image ``b`` at
    ``pb`` (N, 2)."""
    out = np.empty(len(pa))
    u = np.empty((size, size))
    v = np.empty((size, size))
    eye = np.eye(2)
    n = size * size
    for k in range(len(pa)):
        _sample(a, pa[k, 0], pa[k, 1], eye, size // 2, u)
        _sample(b, pb[k, 0], pb[k, 1], eye, size // 2, v)
        u -= u.sum() / n
        v -= v.sum() / n
        out[k] = (u * v).sum() / (np.sqrt((u * u).sum() * (v * v).sum()) + 1e-6)
    return out
