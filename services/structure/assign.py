"""Keypoints given to the chain's bodies by how well they move with each, once the chain's model is known.

Clustering decides from pairwise distances alone, and near a joint it errs: the points of a small link that
turns little about its own axis stay nearly rigid with the link before it and join its cluster, and some points
stay unassigned. With the chain's joint values of every frame, each body's pose is known in every frame, so each
keypoint's observations can be brought into each body's reference coordinates, ``x_k = R_b(k)^T (y_k - t_b(k))``:
on the body it belongs to they stand still (up to noise), on any other they move. Each keypoint goes to the body
on which it scatters least, if that scatter is within its noise; otherwise it is left out.

A body most of whose keypoints scatter about as little on one larger body (within ``TIE`` noise scatters) is a
duplicate of it, a few noisy points of that link that clustered apart: such keypoints go to the larger body (and
learning, left with a body of few keypoints, drops it). Single keypoints that fit two bodies alike (on a joint's
axis) still go where they scatter least.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from services.structure.kinematics import KinematicModel
from shared.geometry import norm
from shared.masked import frame_median, row_median

SCATTER_OF_NOISE = 1.54  # median distance of a 3D Gaussian sample from its centre, in per-axis sigmas
TOLERANCE = 2.0  # a keypoint may scatter this many times what its noise alone gives
TIE = 0.5  # keypoint scatters on two bodies within this many noise scatters are alike
DUPLICATE_SHARE = 0.5  # a body is a duplicate of another when this share of its keypoints fit both alike
BLOCK = 512  # keypoints whose scatters are found together (their frames' arrays a few MB at T = 200)


def reassign(
    model: KinematicModel,
    points: np.ndarray,
    visible: np.ndarray,
    values: np.ndarray,
    sigma: np.ndarray,
    min_frames: int = 10,
) -> KinematicModel:
    """The model with its keypoints (N) given to the chain's bodies (base first) as the module docstring says,
    from the learning frames ``points`` (T, N, 3), ``visible`` (T, N) at joint values ``values`` (T, J) (frames
    with a NaN value are not used), ``sigma`` (N,) the keypoints' per-axis noise. A keypoint of a body outside
    the chain (no joint reaches it) moves to a chain body it fits, and otherwise keeps its body."""
    chain_bodies = [model.base, *model.children]
    usable = np.isfinite(values).all(1)
    pts = points[usable]
    vis = np.asarray(visible[usable], bool) & np.isfinite(pts).all(-1)
    enough = vis.sum(0) >= min_frames
    poses = model.poses(values[usable])
    N = pts.shape[1]
    scatter = np.full((len(chain_bodies), N), np.inf)
    centres = np.full((len(chain_bodies), N, 3), np.nan)
    for block in (slice(s, s + BLOCK) for s in range(0, N, BLOCK)):  # each keypoint on its own: a block at a time
        seen = vis[:, block]
        held = np.where(seen[..., None], pts[:, block], 0.0)
        for i, b in enumerate(chain_bodies):
            R, t = poses[b]
            x = np.einsum("tji,tnj->tni", R, held - t[:, None])  # R^T (y - t)
            c = frame_median(x, seen)
            scatter[i, block] = row_median(norm(x - c).T, seen.T)
            centres[i, block] = c
    best = _undoubled(scatter, enough, TIE * SCATTER_OF_NOISE * np.asarray(sigma))
    cols = np.arange(N)
    fits = enough & (scatter[best, cols] <= TOLERANCE * SCATTER_OF_NOISE * np.asarray(sigma))
    outside = (model.body >= 0) & ~np.isin(model.body, chain_bodies)
    body = np.where(fits, np.asarray(chain_bodies)[best], np.where(outside, model.body, -1))
    X = np.where(fits[:, None], centres[best, cols], np.where(outside[:, None], model.X, np.nan))
    return dataclasses.replace(model, X=X, body=body)


def _undoubled(scatter: np.ndarray, enough: np.ndarray, tie: np.ndarray) -> np.ndarray:
    """The body (row of ``scatter`` (B, N)) of each keypoint: where it scatters least, unless that body is a
    duplicate of a larger one (see the module docstring)."""
    cols = np.arange(scatter.shape[1])
    least = np.argmin(scatter, 0)
    alike = scatter <= scatter[least, cols] + tie
    size = np.bincount(least[enough], minlength=len(scatter))
    best = least.copy()
    for i in np.argsort(size):  # the smallest first: a duplicate's keypoints go to the largest body they fit
        on = enough & (least == i)
        if not on.any():
            continue
        share = alike[:, on].mean(1)
        share[i] = 0.0
        j = int(np.argmax(np.where(size > size[i], share, 0.0)))
        if share[j] >= DUPLICATE_SHARE:  # only larger bodies have a share above 0
            best[on & alike[j]] = j
    return best
