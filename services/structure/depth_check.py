"""The learned bodies against the cameras' depth images: moving surfaces that no body's motion explains.

Each reference-frame pixel of a camera's depth image (on a grid of ``STRIDE`` pixels, away from depth edges) is
a surface point. Carried by a body's poses into a check frame and projected into the same camera, it should be
seen at the depth the pose predicts, or behind something nearer (occluded). Where the depth image shows what
lies more than ``TOLERANCE`` behind it, the body cannot be carrying that point: the camera sees through where
the body puts a surface. A point that every body (the still world included) puts where the camera sees through
in at least ``MIN_SEEN_THROUGH`` of the check frames, and in more than ``SEEN_THROUGH`` of the frames that tell
(those where it is not occluded), is unexplained. A connected set of them covering at least ``MIN_AREA_MM2`` of
surface is a region: a link that got no body of its own (too small or too plain to hold a body's keypoints), or
a link merged into a body it moves against. A body carries points only in the frames where its pose is sure:
where the fit of its keypoints leaves more than ``POSE_RESIDUAL`` times its median residual (and more than
``POSE_RESIDUAL_FLOOR``), its tracks have gone astray there, and a surface it misplaces is not a missing link.

What the check needs travels with the tracks (:class:`DepthViews`): the reference frame's depth and the depth of
a few frames spread over the learning run (:func:`shared.tracks.depth_check_frames`), per camera.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np

from services.structure import diagnostics as dg
from services.structure.joints import Body
from services.structure.rigid import BodyPoses
from shared.geometry import depth_to_world, world_to_pixel
from shared.rig import Camera

if TYPE_CHECKING:
    from services.structure.learn import Learned
    from shared.tracks import Tracks3D

STRIDE = 2  # pixels between the checked points
EDGE = 0.02  # metres of depth across a 5x5 neighbourhood: a point this near a depth edge is not checked
TOLERANCE = 0.015  # metres: seen this far behind a predicted surface point, the camera sees through it
MIN_SEEN_THROUGH, SEEN_THROUGH = 3, 0.25
MIN_AREA_MM2, MIN_POINTS = 40.0, 8
POSE_RESIDUAL, POSE_RESIDUAL_FLOOR = 3.0, 0.002  # times the body's median fit residual; metres


@dataclass(frozen=True)
class DepthViews:
    """Per camera (``cameras`` order): ``reference`` (C, H, W) the reference frame's depth and ``depth``
    (C, K, H, W) that of the learning ``frames`` (K,), metres, 0 where invalid."""

    cameras: tuple[Camera, ...]
    reference: np.ndarray
    frames: np.ndarray
    depth: np.ndarray

    @classmethod
    def from_mm(
        cls, cameras: Sequence[Camera], reference_mm: np.ndarray, frames: Sequence[int], depth_mm: np.ndarray
    ) -> DepthViews:
        """From uint16 millimetres (0 invalid), as recordings and the bus carry depth; raises ``ValueError``
        where the shapes do not match the cameras."""
        ref, depth = np.asarray(reference_mm), np.asarray(depth_mm)
        C, K = len(cameras), len(frames)
        if ref.ndim != 3 or ref.shape[0] != C or depth.shape != (C, K, *ref.shape[1:]):
            raise ValueError(
                f"depth check images of shape {ref.shape} and {depth.shape} do not fit {C} cameras and {K} frames"
            )
        scale = np.float32(1e-3)
        return cls(
            tuple(cameras), ref.astype(np.float32) * scale, np.asarray(frames, int), depth.astype(np.float32) * scale
        )


@dataclass(frozen=True)
class Region:
    """A moving surface no body explains, seen by ``camera``: ``points`` checked points of it (``STRIDE``
    apart), ``area_mm2`` of surface, centred on pixel ``uv`` and world point ``centre`` (metres); ``body``: the
    body that explains it best (learner id; -1: the still world), which puts it where the camera sees through in
    ``seen_through`` of the frames that tell; ``tracks`` tracks start on it, ``unassigned`` of them in no body."""

    camera: str
    points: int
    area_mm2: float
    uv: tuple[float, float]
    centre: tuple[float, float, float]
    body: int
    seen_through: float
    tracks: int
    unassigned: int


def _checked_points(camera: Camera, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels ``(v, u)`` of the grid with a valid depth away from depth edges, and their world points (n, 3)."""
    valid = depth > 0
    box = np.ones((5, 5), np.uint8)
    spread = cv2.dilate(depth, box) - cv2.erode(np.where(valid, depth, np.float32(1e3)), box)
    keep = valid & (spread < EDGE)
    grid = np.zeros_like(keep)
    grid[::STRIDE, ::STRIDE] = True
    v, u = np.nonzero(keep & grid)
    return v, u, depth_to_world(camera.K, camera.T_world_cam, depth)[v, u]


def _seen_through(
    camera: Camera, depth: np.ndarray, X: np.ndarray, R: np.ndarray, t: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For points ``X`` (n, 3) carried by poses ``R`` (K, 3, 3), ``t`` (K, 3) (``valid`` (K,)) into the check
    frames' ``depth`` (K, H, W): in how many frames the camera sees through them, and in how many it tells
    (sees them at their depth or through them)."""
    H, W = depth.shape[1:]
    through = np.zeros(len(X), int)
    told = np.zeros(len(X), int)
    for k in np.flatnonzero(valid):
        uv, z = world_to_pixel(camera.K, camera.T_world_cam, X @ R[k].T + t[k])  # NaN pixels behind the camera
        u, v = np.rint(uv[:, 0]), np.rint(uv[:, 1])
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        seen = np.zeros(len(X), np.float32)
        seen[inside] = depth[k, v[inside].astype(int), u[inside].astype(int)]
        known = seen > 0
        behind = known & (seen > z + TOLERANCE)
        through += behind
        told += behind | (known & (np.abs(seen - z) <= TOLERANCE))
    return through, told


def sure_poses(poses: BodyPoses) -> np.ndarray:
    """The frames (T,) in which a body's pose places its surface (module docstring)."""
    valid = poses.valid
    if not valid.any():
        return valid
    limit = max(POSE_RESIDUAL * float(np.median(poses.residual[valid])), POSE_RESIDUAL_FLOOR)
    return valid & (poses.residual <= limit)


def unexplained(
    views: DepthViews,
    bodies: Sequence[Body],
    uv: np.ndarray | None = None,
    camera: np.ndarray | None = None,
    labels: np.ndarray | None = None,
) -> list[Region]:
    """The regions (module docstring) of every camera, largest first. ``bodies``: the learned bodies, their poses
    over the learning frames; ``uv`` (N, 2), ``camera`` (N,), ``labels`` (N,): the tracks' reference pixels,
    cameras (index into ``views.cameras``) and bodies (-1 in none), to count the tracks that start on a region."""
    still = (np.broadcast_to(np.eye(3), (len(views.frames), 3, 3)), np.zeros((len(views.frames), 3)))
    carriers = [(-1, *still, np.ones(len(views.frames), bool))]
    carriers += [
        (b, body.poses.R[views.frames], body.poses.t[views.frames], sure_poses(body.poses)[views.frames])
        for b, body in enumerate(bodies)
    ]
    regions = []
    for c, cam in enumerate(views.cameras):
        v, u, X = _checked_points(cam, views.reference[c])
        best = np.full(len(X), np.inf)
        best_body = np.full(len(X), -1)
        todo = np.arange(len(X))
        for b, R, t, valid in carriers:  # the still world first: most of a scene stands still
            through, told = _seen_through(cam, views.depth[c], X[todo], R, t, valid)
            fails = (through >= MIN_SEEN_THROUGH) & (through > SEEN_THROUGH * told)
            share = np.where(fails, through / np.maximum(told, 1), 0.0)
            better = share < best[todo]
            best[todo[better]], best_body[todo[better]] = share[better], b
            todo = todo[fails]
        mine = np.zeros(0, int) if uv is None or camera is None else np.flatnonzero(camera == c)
        starts = np.zeros((0, 2)) if uv is None else uv[mine]
        mine_labels = np.zeros(len(mine), int) if labels is None else labels[mine]
        found = (v[todo], u[todo], X[todo], best[todo], best_body[todo])
        regions += _regions(cam, views.reference[c], found, starts, mine_labels)
    return sorted(regions, key=lambda r: -r.area_mm2)


def _regions(
    cam: Camera,
    reference: np.ndarray,
    found: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    starts: np.ndarray,
    labels: np.ndarray,
) -> list[Region]:
    """The connected sets of the unexplained points ``found`` (pixel rows, columns, world points, shares seen
    through, best bodies) big enough to be regions; ``starts`` (n, 2): the reference pixels of the camera's tracks,
    ``labels`` (n,) their bodies."""
    v, u, X, share, body = found
    mask = np.zeros(reference.shape, np.uint8)
    mask[v, u] = 1
    n, label = cv2.connectedComponents(cv2.dilate(mask, np.ones((STRIDE + 1, STRIDE + 1), np.uint8)), connectivity=8)
    of = label[v, u]
    pu = np.clip(np.rint(starts[:, 0]).astype(int), 0, reference.shape[1] - 1)
    pv = np.clip(np.rint(starts[:, 1]).astype(int), 0, reference.shape[0] - 1)
    track_region = label[pv, pu]
    out = []
    for i in range(1, n):
        sel = of == i
        z = reference[v[sel], u[sel]]
        area = float(np.sum((z / cam.K[0, 0]) * (z / cam.K[1, 1]))) * STRIDE**2 * 1e6
        if sel.sum() < MIN_POINTS or area < MIN_AREA_MM2:
            continue
        on = track_region == i
        cx, cy, cz = X[sel].mean(0)
        out.append(
            Region(
                camera=cam.id,
                points=int(sel.sum()),
                area_mm2=round(area, 1),
                uv=(float(u[sel].mean()), float(v[sel].mean())),
                centre=(float(cx), float(cy), float(cz)),
                body=int(np.bincount(body[sel] + 1).argmax()) - 1,
                seen_through=float(share[sel].mean()),
                tracks=int(on.sum()),
                unassigned=int((labels[on] < 0).sum()),
            )
        )
    return out


def checked(learned: Learned, tracks: Tracks3D, views: DepthViews) -> Learned:
    """``learned`` with an ``unseen_surface`` diagnostic for each region that ``views`` show; ``tracks``: the
    learning frames' tracks (``learned``'s)."""
    index = {cid: i for i, cid in enumerate(c.id for c in views.cameras)}
    if set(tracks.camera_ids) - index.keys():
        raise ValueError(
            f"the depth check's cameras {sorted(index)} miss some of the tracks' {list(tracks.camera_ids)}"
        )
    order = np.array([index[cid] for cid in tracks.camera_ids], int)  # tracks without camera ids: the views' order
    camera = order[tracks.camera.astype(int)] if len(order) else tracks.camera.astype(int)
    if len(views.frames) and not 0 <= views.frames.min() <= views.frames.max() < tracks.frames:
        raise ValueError(f"depth check frames {views.frames.tolist()} outside the {tracks.frames} learning frames")
    ref = learned.config.reference_frame
    regions = unexplained(views, learned.bodies, tracks.uv[ref], camera, learned.labels)
    return replace(learned, diagnostics=[*learned.diagnostics, *map(unseen, regions)])


def unseen(region: Region) -> dg.Diagnostic:
    """The ``unseen_surface`` diagnostic of ``region``."""
    near = "the still world" if region.body < 0 else "body {0}"
    where = ", ".join(f"{x:.3f}" for x in region.centre)
    return dg.Diagnostic(
        "unseen_surface",
        () if region.body < 0 else (region.body,),
        f"camera {region.camera}: a surface of {region.area_mm2:.0f} mm^2 about pixel ({region.uv[0]:.0f}, "
        f"{region.uv[1]:.0f}) (world {where} m) moves as no learned body does: where {near}, its best fit, "
        f"carries it, the depth image sees through it in {region.seen_through:.0%} of the frames that tell. A "
        f"link without a body of its own (too small or too plain for keypoints), or one merged into "
        f"{'the world' if region.body < 0 else 'body {0}'}; {_tracks(region)}",
        {
            "camera": region.camera,
            "area_mm2": region.area_mm2,
            "pixels": region.points * STRIDE**2,
            "pixel_u": round(region.uv[0], 1),
            "pixel_v": round(region.uv[1], 1),
            "x_m": round(region.centre[0], 4),
            "y_m": round(region.centre[1], 4),
            "z_m": round(region.centre[2], 4),
            "seen_through": round(region.seen_through, 3),
            "tracks": region.tracks,
            "unassigned_tracks": region.unassigned,
        },
    )


def _tracks(region: Region) -> str:
    if not region.tracks:
        return "no track starts on it"
    many = region.tracks > 1
    return f"{region.tracks} track{'s start' if many else ' starts'} on it, {region.unassigned} in no body"
