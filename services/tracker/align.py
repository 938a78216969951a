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

CONVERGED_PX = 0.01  # a Gauss-Newton step this small ends a track's alignment (for a warp entry too)
WARP_STEP = 0.1  # the most a warp entry may change in one Gauss-Newton step of :func:`affine`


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


@numba.njit(cache=True, nogil=True, inline="always")
def _template(reference: np.ndarray, tmpl: np.ndarray) -> float:
    """``tmpl`` = ``reference`` (P, P) less its mean; returns its energy."""
    tmpl[:] = reference
    tmpl -= tmpl.sum() / tmpl.size
    return (tmpl * tmpl).sum()


@numba.njit(cache=True, nogil=True, inline="always")
def _gain(wide: np.ndarray, P: int, t2: float) -> tuple[float, float]:
    """The mean of the inner P x P samples of ``wide`` ((P + 2) x (P + 2), a border for the gradients) and the
    scale that gives them the zero-mean template's energy ``t2``: the contrast normalisation of the alignment."""
    mean = 0.0
    for r in range(1, P + 1):
        for s in range(1, P + 1):
            mean += wide[r, s]
    mean /= P * P
    p2 = 0.0
    for r in range(1, P + 1):
        for s in range(1, P + 1):
            p2 += (wide[r, s] - mean) ** 2
    return mean, np.sqrt(t2 / max(p2, 1e-6))


@numba.njit(cache=True, nogil=True, inline="always")
def _term(
    wide: np.ndarray, r: int, s: int, inv: tuple[float, float, float, float], mean: float, scale: float, t: float
) -> tuple[float, float, float]:
    """At grid sample (r, s): the normalised image gradient in image axes (the grid's central differences
    through ``inv``, A^-1 row by row: image gradient = A^-T grid gradient) and the residual against the
    template value ``t``."""
    gu = 0.5 * (wide[r + 1, s + 2] - wide[r + 1, s])
    gv = 0.5 * (wide[r + 2, s + 1] - wide[r, s + 1])
    gx = scale * (inv[0] * gu + inv[2] * gv)
    gy = scale * (inv[1] * gu + inv[3] * gv)
    return gx, gy, scale * (wide[r + 1, s + 1] - mean) - t


@numba.njit(cache=True, nogil=True, inline="always")
def _score(img: np.ndarray, x: float, y: float, A: np.ndarray, tmpl: np.ndarray, t2: float, patch: np.ndarray) -> float:
    """Zero-mean NCC of the zero-mean template ``tmpl`` (energy ``t2``) and ``img`` sampled around (x, y) on the
    grid warped by ``A``."""
    _sample(img, x, y, A, tmpl.shape[0] // 2, patch)
    patch -= patch.sum() / patch.size
    return (tmpl * patch).sum() / (np.sqrt(t2 * (patch * patch).sum()) + 1e-6)


@numba.njit(cache=True, nogil=True)
def anchor(
    img: np.ndarray, uv: np.ndarray, A: np.ndarray, reference: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (L, 2) of tracks at ``uv`` (L, 2) in ``img`` (H, W) aligned to their ``reference`` patches
    (L, P, P) sampled on grids warped by ``A`` (L, 2, 2) (steps of at most a pixel each, until one is below
    ``CONVERGED_PX``), and the NCC (L,) of the aligned patches."""
    L, P = reference.shape[0], reference.shape[1]
    half = P // 2
    pos = uv.astype(np.float64).copy()
    score = np.empty(L)
    wide = np.empty((P + 2, P + 2))
    patch = np.empty((P, P))
    tmpl = np.empty((P, P))
    for k in range(L):
        t2 = _template(reference[k], tmpl)
        a, b, c, d = A[k, 0, 0], A[k, 0, 1], A[k, 1, 0], A[k, 1, 1]
        det = a * d - b * c
        if abs(det) < 1e-6:  # a degenerate warp (collinear neighbours): the grid's own axes
            det, a, b, c, d = 1.0, 1.0, 0.0, 0.0, 1.0
        inv = (d / det, -b / det, -c / det, a / det)  # A^-1
        for _ in range(iterations):
            _sample(img, pos[k, 0], pos[k, 1], A[k], half + 1, wide)
            mean, scale = _gain(wide, P, t2)
            h00 = h01 = h11 = b0 = b1 = 0.0
            for r in range(P):
                for s in range(P):
                    gx, gy, e = _term(wide, r, s, inv, mean, scale, tmpl[r, s])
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
        score[k] = _score(img, pos[k, 0], pos[k, 1], A[k], tmpl, t2, patch)
    return pos, score


@numba.njit(cache=True, nogil=True)
def affine(
    img: np.ndarray, uv: np.ndarray, A: np.ndarray, reference: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`anchor`, but the warps are refined too: Gauss-Newton (Levenberg-damped) on the translation and
    the four entries of each ``A``, each step at most a pixel and ``WARP_STEP`` per entry. Where the warp from
    the neighbours' motion is only roughly right (a turned face's foreshortening), the patch matches again only
    once its warp does. Returns the positions (L, 2), the warps (L, 2, 2) and the NCC (L,)."""
    L, P = reference.shape[0], reference.shape[1]
    half = P // 2
    pos = uv.astype(np.float64).copy()
    W = A.astype(np.float64).copy()
    score = np.empty(L)
    wide = np.empty((P + 2, P + 2))
    patch = np.empty((P, P))
    tmpl = np.empty((P, P))
    H = np.empty((6, 6))
    g = np.empty(6)
    J = np.empty(6)
    for k in range(L):
        t2 = _template(reference[k], tmpl)
        for _ in range(iterations):
            a, b, c, d = W[k, 0, 0], W[k, 0, 1], W[k, 1, 0], W[k, 1, 1]
            det = a * d - b * c
            if abs(det) < 1e-3:  # collapsed: no further step
                break
            inv = (d / det, -b / det, -c / det, a / det)
            _sample(img, pos[k, 0], pos[k, 1], W[k], half + 1, wide)
            mean, scale = _gain(wide, P, t2)
            H[:] = 0.0
            g[:] = 0.0
            for r in range(P):
                for s in range(P):
                    gx, gy, e = _term(wide, r, s, inv, mean, scale, tmpl[r, s])
                    u, v = s - half, r - half
                    J[0], J[1], J[2], J[3], J[4], J[5] = gx, gy, gx * u, gx * v, gy * u, gy * v
                    for i in range(6):
                        g[i] -= J[i] * e
                        for j in range(i, 6):
                            H[i, j] += J[i] * J[j]
            for i in range(6):
                H[i, i] += 1e-3 + 1e-2 * H[i, i]
                for j in range(i):
                    H[i, j] = H[j, i]
            step = np.linalg.solve(H, g)
            f = min(1.0, 1.0 / max(abs(step[0]), abs(step[1]), 1e-12))
            f = min(f, WARP_STEP / max(np.abs(step[2:]).max(), 1e-12))
            pos[k, 0] += f * step[0]
            pos[k, 1] += f * step[1]
            W[k, 0, 0] += f * step[2]
            W[k, 0, 1] += f * step[3]
            W[k, 1, 0] += f * step[4]
            W[k, 1, 1] += f * step[5]
            if f * max(abs(step[0]), abs(step[1])) < CONVERGED_PX and f * np.abs(step[2:]).max() < CONVERGED_PX:
                break
        score[k] = _score(img, pos[k, 0], pos[k, 1], W[k], tmpl, t2, patch)
    return pos, W, score


def local_warps(x: np.ndarray, y: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(L, 2, 2) a track's local image motion ``A`` from its neighbours: the least-squares linear maps from
    their offsets ``x`` (L, K, 2) to the track in one frame to their offsets ``y`` (L, K, 2) in another, over the
    pairs ``ok`` (L, K). The identity where fewer than 3 pairs fix one, or where it would collapse the patch
    (collinear neighbours leave a direction undetermined)."""
    x = np.where(ok[..., None], x, 0.0)
    y = np.where(ok[..., None], y, 0.0)
    xtx = np.einsum("lki,lkj->lij", x, x) + 1e-3 * np.eye(2)
    A = np.swapaxes(np.linalg.solve(xtx, np.einsum("lki,lkj->lij", x, y)), 1, 2)
    A[(ok.sum(1) < 3) | (np.abs(np.linalg.det(A)) < 0.1)] = np.eye(2)
    return A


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


def patch_ncc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Zero-mean normalised cross-correlation of patch stacks (N, P, P) -> (N,)."""
    a = a - a.mean(axis=(1, 2), keepdims=True)
    b = b - b.mean(axis=(1, 2), keepdims=True)
    num = (a * b).sum(axis=(1, 2))
    den = np.sqrt((a * a).sum(axis=(1, 2)) * (b * b).sum(axis=(1, 2))) + 1e-6
    return num / den
