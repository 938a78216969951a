"""Depth-aided completion of 2D tracks: a point its tracker lost is seen again where the points that move
rigidly with it say it is, and the depth there says nothing covers it.

A patch tracker loses points whose look changes while they stay in view (a face turning away from the camera,
the background showing at a silhouette): on the bench's UR5 scene most of the observations the ``klt`` backend
misses are of tracks lost for good while their points were visible. A learned tracker infers such points from
the points around them; with depth this is geometry:

1. Every visible observation is lifted into the camera frame with its depth (the median of 3 x 3 pixels, where
   most of them are valid).
2. A track's *partners* are those of its ``candidates`` nearest tracks (in 3D, in the reference frame) whose 3D
   distance to it varied by less than ``partner_std`` (std) over at least ``partner_frames`` frames both were
   seen in: points of the same rigid body, as far as the sequence shows.
3. For each frame a track is hidden in, its ``partners`` nearest partners seen there fix the rigid motion from
   the reference frame (Kabsch, trimmed twice: partners farther than ``max(trim_abs, 2.5 x median)`` from the
   fit are dropped, for a partner across a joint that had barely moved). Fits with fewer than ``min_partners``
   partners, with partners on a line, or with an RMS residual over ``max_residual`` give nothing.
4. The depth test, as a renderer decides visibility: where the depth measured at the predicted pixel (the
   median of 3 x 3 pixels, or at a depth edge, where the sensor drops most pixels, the nearest valid one) is the
   predicted depth within ``z_tol``, the point is in view there. Something nearer covers it; farther away, the
   prediction is off the surface.
5. Before any of this, observations the tracker calls visible are checked the same way. A track's *robust
   partners* are those of 2 with the distance kept within ``partner_std`` of its median in 70 % of the frames
   both were seen in (the frames in which a track went wrong do not cost it its partners). Where they fix a good
   fit and the observation lies farther than ``max(verify_abs, verify_rms x fit RMS)`` from where they put it,
   the tracker followed something else (an occluder sliding over the point drags its patch along): the
   observation is dropped, and steps 3-4 (with the partners of step 2 found again without it) place it again
   where the point is in view. A whole neighbourhood dragged alike is not caught this way; its depth usually is
   (the lift's jump test).
6. The position is refined by aligning the track's reference patch (``patch`` px), warped by the partners'
   affine image motion, where the aligned patch matches (NCC >= ``refine_ncc``, moved < ``refine_shift`` px);
   elsewhere it is the prediction.

``bench.tracker`` (UR5 multisine, seed 1) measures what this adds to the ``klt`` backend.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np

from services.tracker import align
from services.tracker.interface import Tracks2D
from services.tracker.queries import gray
from shared.geometry import kabsch, project, unproject
from shared.masked import row_median

TRIMS = 2  # rounds of dropping the partners that do not fit
TRIM_MEDIANS = 2.5  # ... farther from the fit than this many times the median partner residual
MIN_SPREAD = 0.003  # m: the partners' second principal spread; below it they lie on a line (a free turn about it)
ALIGN_ITERATIONS = 8
DEPTH_WINDOW = 3  # px: the side of the window depth is read in (:func:`_depth_at`)
MIN_NEAREST = 2  # valid pixels there, at least, for the nearest surface
ROBUST_QUANTILE = 0.7  # a robust partner keeps its distance (within partner_std) in this share of the frames


@dataclass(frozen=True)
class CompletionConfig:
    candidates: int = 96
    partner_frames: int = 10
    partner_std: float = 0.005  # m
    partners: int = 12
    min_partners: int = 4
    trim_abs: float = 0.004  # m
    max_residual: float = 0.005  # m
    z_tol: float = 0.015  # m
    refine_ncc: float = 0.6
    refine_shift: float = 3.0  # px
    patch: int = 11  # px
    verify_abs: float = 0.01  # m
    verify_rms: float = 5.0


def complete(
    tracks: Tracks2D,
    frames: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    ref_frame: int = 0,
    config: CompletionConfig | None = None,
) -> Tracks2D:
    """``tracks`` of one camera with hidden observations completed (see the module docstring). ``frames``:
    (T, H, W, 3) uint8 RGB; ``depth``: (T, H, W) metres (0 or NaN invalid); ``K``: (3, 3)."""
    c = config or CompletionConfig()
    uv, vis = tracks.uv.copy(), tracks.visible.copy()
    T, N = vis.shape
    z = np.full((T, N), np.nan, np.float32)
    tk, tn = np.nonzero(vis)
    z[tk, tn] = _depth_at(depth, tk, uv[tk, tn])[0]
    X = unproject(K, np.nan_to_num(uv), z).astype(np.float32)  # (T, N, 3), NaN where unseen
    seen = np.isfinite(z)
    cand, _, robust = partners(X, seen, ref_frame, c)
    if cand.shape[1] < c.min_partners:
        return tracks
    k, i = _away_from_reference(vis & seen[ref_frame][None, :], ref_frame)  # visible: check them
    R, t, good, _, _, rms = _partner_fits(X, seen, ref_frame, k, i, cand, robust, c)
    k, i, R, t, rms = k[good], i[good], R[good], t[good], rms[good]
    off = np.linalg.norm(X[k, i] - np.einsum("lij,lj->li", R, X[ref_frame, i]) - t, axis=1)
    wrong = off > np.maximum(c.verify_abs, c.verify_rms * rms)
    vis[k[wrong], i[wrong]] = False
    seen[k[wrong], i[wrong]] = False
    cand, partner, _ = partners(X, seen, ref_frame, c)  # from what is left
    k, i = _away_from_reference(~vis & seen[ref_frame][None, :], ref_frame)  # hidden: complete them
    R, t, good, js, sel, _ = _partner_fits(X, seen, ref_frame, k, i, cand, partner, c)
    k, i, R, t, js, sel = k[good], i[good], R[good], t[good], js[good], sel[good]
    p, zp = project(K, np.einsum("lij,lj->li", R, X[ref_frame, i]) + t)
    H, W = depth.shape[1:]
    m = c.patch / 2 + 1
    inside = (p[:, 0] >= m) & (p[:, 1] >= m) & (p[:, 0] < W - m) & (p[:, 1] < H - m)
    median, nearest = _depth_at(depth, k, p)
    zo = np.where(np.isfinite(median), median, nearest)
    ok = inside & (np.abs(zo - zp) < c.z_tol)
    k, i, p, js, sel = k[ok], i[ok], p[ok], js[ok], sel[ok]
    if len(k):
        uv[k, i] = _refined(frames, uv, ref_frame, k, i, p, js, sel, c)
        vis[k, i] = True
    return replace(tracks, uv=uv, visible=vis)


def _away_from_reference(mask: np.ndarray, ref: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames and tracks (L,), (L,) of the observations in ``mask`` (T, N) outside the reference frame."""
    k, i = np.nonzero(mask)
    away = k != ref
    return k[away], i[away]


def _partner_fits(
    X: np.ndarray,
    seen: np.ndarray,
    ref: int,
    k: np.ndarray,
    i: np.ndarray,
    cand: np.ndarray,
    partner: np.ndarray,
    c: CompletionConfig,
) -> tuple[np.ndarray, ...]:
    """The rigid motion from the reference frame to frames ``k`` (L,) of tracks ``i`` (L,) fixed by their nearest
    ``partner`` tracks seen there (step 3): R (L, 3, 3), t (L, 3), whether the fit is good (L,), the partners used
    (L, P), which of them it kept (L, P) and the fit's RMS residual over them (L,), metres."""
    usable = partner[i] & seen[k[:, None], cand[i]]  # (L, M), nearest first
    first = np.argsort(~usable, axis=1, kind="stable")[:, : c.partners]  # the nearest usable ones ...
    js = np.take_along_axis(cand[i], first, axis=1)  # (L, P)
    sel = np.take_along_axis(usable, first, axis=1)  # ... where there are that many
    A = np.nan_to_num(X[ref][js])
    B = np.nan_to_num(X[k[:, None], js])
    R, t, sel = _trimmed_fit(A, B, sel, c.trim_abs)
    r = np.linalg.norm(A @ np.swapaxes(R, 1, 2) + t[:, None] - B, axis=-1)
    rms = np.sqrt((r**2 * sel).sum(1) / np.maximum(sel.sum(1), 1))
    good = (sel.sum(1) >= c.min_partners) & (rms < c.max_residual) & (_spread(A, sel) >= MIN_SPREAD)
    return R, t, good, js, sel, rms


def _depth_at(depth: np.ndarray, k: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth of frames ``k`` (L,) of ``depth`` (T, H, W) in the ``DEPTH_WINDOW`` x ``DEPTH_WINDOW`` pixels around
    the ones nearest ``uv`` (L, 2), of their valid pixels (not 0 or NaN): the median (L,), where most are valid
    (the sensor's noise is a few millimetres a pixel), and the nearest (L,), where at least ``MIN_NEAREST`` are
    (a structured-light sensor drops most of the pixels at a depth edge: the surface nearest the camera there is
    the one that would cover a point). NaN where there are too few valid pixels, or off the image."""
    H, W = depth.shape[1:]
    if len(k) == 0:
        return np.zeros(0, np.float32), np.zeros(0, np.float32)
    r = DEPTH_WINDOW // 2
    u = np.rint(np.nan_to_num(uv[:, 0], nan=-1.0)).astype(int)
    v = np.rint(np.nan_to_num(uv[:, 1], nan=-1.0)).astype(int)
    inside = (u >= r) & (v >= r) & (u < W - r) & (v < H - r)
    span = np.arange(-r, r + 1)
    rows = np.clip(v[:, None, None] + span[None, :, None], 0, H - 1)
    cols = np.clip(u[:, None, None] + span[None, None, :], 0, W - 1)
    win = depth[k[:, None, None], rows, cols].reshape(len(k), -1).astype(np.float32)
    win = np.sort(np.where(win > 0, win, np.inf), axis=1)  # invalid (0 or NaN) last
    valid = np.isfinite(win).sum(1)
    median = win[np.arange(len(k)), np.maximum(valid - 1, 0) // 2]
    return (
        np.where(inside & (2 * valid > win.shape[1]), median, np.nan),
        np.where(inside & (valid >= MIN_NEAREST), win[:, 0], np.nan),
    )


def partners(
    X: np.ndarray, seen: np.ndarray, ref: int, c: CompletionConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, M) each track's ``candidates`` nearest tracks in the reference frame (nearest first; tracks unseen
    there are never candidates), (N, M) which of them are its rigid partners, and (N, M) its robust partners
    (the spread of their distance by a quantile of its deviations, :data:`ROBUST_QUANTILE`)."""
    at_ref = np.flatnonzero(seen[ref])
    M = min(c.candidates, len(at_ref) - 1)
    if M < 1:
        none = np.zeros((len(seen[0]), 0), bool)
        return np.zeros((len(seen[0]), 0), int), none, none
    Xr = np.nan_to_num(X[ref], nan=np.inf)
    d = np.linalg.norm(Xr[:, None] - X[ref, at_ref][None], axis=-1)
    d[at_ref, np.arange(len(at_ref))] = np.inf  # not its own partner
    d = np.nan_to_num(d, nan=np.inf)
    cand = at_ref[np.argsort(d, axis=1)[:, :M]]  # (N, M)
    n, var, spread = _distance_spread(X, seen, cand)
    enough = n >= c.partner_frames
    return cand, enough & (var < c.partner_std**2), enough & (spread < c.partner_std)


@numba.njit(cache=True, nogil=True)
def _distance_spread(X: np.ndarray, seen: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each track i and candidate ``cand[i, m]``: the frames (N, M) both were ``seen`` (T, N) in, and the
    variance (N, M) of their distance there (points ``X`` (T, N, 3)) and its deviation from the median that
    ``ROBUST_QUANTILE`` of those frames keep within (N, M)."""
    T, N, M = len(X), cand.shape[0], cand.shape[1]
    count = np.zeros((N, M), np.int64)
    var = np.zeros((N, M))
    spread = np.zeros((N, M))
    dist = np.empty(T)
    for i in range(N):
        for m in range(M):
            j = cand[i, m]
            n = 0
            for t in range(T):
                if seen[t, i] and seen[t, j]:
                    dist[n] = np.sqrt(
                        (X[t, i, 0] - X[t, j, 0]) ** 2 + (X[t, i, 1] - X[t, j, 1]) ** 2 + (X[t, i, 2] - X[t, j, 2]) ** 2
                    )
                    n += 1
            count[i, m] = n
            if n:
                d = dist[:n]
                var[i, m] = d.var()
                spread[i, m] = np.quantile(np.abs(d - np.median(d)), ROBUST_QUANTILE)
    return count, var, spread


def _trimmed_fit(
    A: np.ndarray, B: np.ndarray, sel: np.ndarray, trim_abs: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kabsch from ``A`` to ``B`` (L, M, 3) over the partners ``sel`` (L, M), dropping those that do not fit
    (:data:`TRIMS` rounds); R (L, 3, 3), t (L, 3) and the partners kept."""
    R, t = kabsch(A, B, sel)
    for _ in range(TRIMS):
        r = np.linalg.norm(A @ np.swapaxes(R, 1, 2) + t[:, None] - B, axis=-1)
        med = np.nan_to_num(row_median(r, sel))[:, None]  # 0 where none are left
        sel = sel & (r <= np.maximum(trim_abs, TRIM_MEDIANS * med))
        R, t = kabsch(A, B, sel)
    return R, t, sel


def _spread(A: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """(L,) the second principal standard deviation of the points ``A`` (L, M, 3) selected by ``sel``."""
    w = sel[..., None].astype(float)
    n = np.maximum(w.sum(1), 1)
    centred = (A - (A * w).sum(1)[:, None] / n[:, None]) * w
    cov = np.swapaxes(centred, 1, 2) @ centred / n[:, None]
    return np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, 1], 0.0))


def _refined(
    frames: np.ndarray,
    uv: np.ndarray,
    ref: int,
    k: np.ndarray,
    i: np.ndarray,
    p: np.ndarray,
    js: np.ndarray,
    sel: np.ndarray,
    c: CompletionConfig,
) -> np.ndarray:
    """Positions (L, 2) of tracks ``i`` in frames ``k`` predicted at ``p``: the reference patches aligned there,
    warped by the partners' (``js`` where ``sel``) affine image motion, where they match; else ``p``."""
    warp = align.local_warps(uv[ref][js] - uv[ref, i][:, None], uv[k[:, None], js] - p[:, None], sel)
    reference = align.patches(gray(frames[ref]), uv[ref, i], c.patch)
    out = p.copy()
    for f in np.unique(k):
        at = np.flatnonzero(k == f)
        pos, score = align.anchor(
            gray(frames[f]), p[at], np.ascontiguousarray(warp[at]), reference[at], ALIGN_ITERATIONS
        )
        moved = np.linalg.norm(pos - p[at], axis=1)
        good = (score >= c.refine_ncc) & (moved < c.refine_shift)
        out[at[good]] = pos[good]
    return out.astype(np.float32)
