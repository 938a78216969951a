"""Ground truth of a simulated dataset: ``ground_truth.json`` (contracts), the rendered ``scene.xml``, and the
ground-truth point tracks that the tracker's metrics and the oracle tracker are measured with.

A point track starts at a pixel of a camera in the reference frame: its true 3D point is the ideal depth there
(bilinear inside one body, nearest at body edges), it moves rigidly with the link it lies on, and it is visible
in frame k when it projects inside the image in front of the camera and the ideal depth rendered at frame k
agrees with its depth (within ``max(VIS_TOL_M, VIS_TOL_REL * z)``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.sim.render import RigRenderer
from services.sim.scene import Scene, build_scene
from shared.geometry import invert_transform, pixel_to_world, world_to_pixel
from shared.rig import Camera, load_rig

VIS_TOL_M = 0.006
VIS_TOL_REL = 0.005


def ground_truth_doc(scene: Scene, qpos: np.ndarray, fps: float) -> dict[str, Any]:
    """The ``ground_truth.json`` document for joint values ``qpos`` (T, J); axes and anchors at frame 0."""
    scene.set_qpos(qpos[0])
    axes, anchors = scene.joint_axes_world()
    return {
        "joints": [
            {
                "name": j.name,
                "type": j.type,
                "parent_body": j.parent_body,
                "child_body": j.child_body,
                "axis_world": axes[i].tolist(),
                "anchor_world": anchors[i].tolist(),
                "range": list(j.range),
            }
            for i, j in enumerate(scene.joints)
        ],
        "qpos": np.asarray(qpos).tolist(),
        "bodies": scene.body_names,
        "links": scene.links,
        "fps": fps,
    }


@dataclass(frozen=True)
class PointTracks:
    """Ground-truth tracks of N query pixels. ``points``: (T, N, 3) world metres; ``uv``: (T, N, 2) pixels in the
    query camera; ``visible``: (T, N) bool; ``link``: (N,) index into :attr:`GroundTruth.link_names`, -1 where the
    query pixel saw nothing."""

    points: np.ndarray
    uv: np.ndarray
    visible: np.ndarray
    link: np.ndarray


def _sample_depth(depth: np.ndarray, body: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth (N,) and body id (N,) at sub-pixel ``uv`` (N, 2): bilinear where the 2x2 cell is one body."""
    h, w = depth.shape
    u = np.clip(uv[:, 0], 0, w - 1.001)
    v = np.clip(uv[:, 1], 0, h - 1.001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    cell_d = np.stack([depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]], 1)
    cell_b = np.stack([body[v0, u0], body[v0, u0 + 1], body[v0 + 1, u0], body[v0 + 1, u0 + 1]], 1)
    wts = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], 1)
    ui, vi = np.clip(np.rint(uv[:, 0]).astype(int), 0, w - 1), np.clip(np.rint(uv[:, 1]).astype(int), 0, h - 1)
    nearest_d, nearest_b = depth[vi, ui], body[vi, ui]
    uniform = (cell_b == cell_b[:, :1]).all(1) & (cell_d > 0).all(1)
    d = np.where(uniform, (cell_d * wts).sum(1), nearest_d)
    return d, nearest_b


class GroundTruth:
    """The ground truth of a recorded dataset: its scene, cameras and joint values, and true point tracks."""

    def __init__(self, scene: Scene, cameras: list[Camera], qpos: np.ndarray) -> None:
        self.scene = scene
        self.cameras = {c.id: c for c in cameras}
        self.qpos = qpos
        self.link_names = scene.link_names
        self._link_index = np.array([self.link_names.index(link) for link in scene.links])

    @classmethod
    def load(cls, dataset: Path) -> GroundTruth:
        dataset = Path(dataset)
        doc = json.loads((dataset / "ground_truth.json").read_text())
        cameras = load_rig(dataset / "rig.yaml")
        scene = build_scene(dataset / "scene.xml", None, texture=False, rng=np.random.default_rng(0))
        return cls(scene, cameras, np.asarray(doc["qpos"], dtype=float))

    @property
    def frames(self) -> int:
        return len(self.qpos)

    def body_poses(self) -> np.ndarray:
        """``T_world_body`` (T, B, 4, 4) of every MuJoCo body in every frame."""
        out = np.empty((self.frames, self.scene.model.nbody, 4, 4))
        for k, q in enumerate(self.qpos):
            self.scene.set_qpos(q)
            out[k] = self.scene.body_poses()
        return out

    def point_tracks(self, queries: dict[str, np.ndarray], ref_frame: int = 0) -> dict[str, PointTracks]:
        """True tracks of query pixels ``queries[camera_id]`` (N, 2) given in frame ``ref_frame``."""
        cams = [self.cameras[c] for c in queries]
        renderer = RigRenderer(self.scene, cams)
        try:
            views = []
            for k, q in enumerate(self.qpos):
                self.scene.set_qpos(q)
                v = renderer.render(segmentation=True) if k == ref_frame else renderer.render(segmentation=False)
                views.append(v.depth)
                if k == ref_frame:
                    ref_body = v.body
            poses = self.body_poses()
        finally:
            renderer.close()
        assert ref_body is not None
        out = {}
        for ci, cam in enumerate(cams):
            uv_ref = np.asarray(queries[cam.id], dtype=float).reshape(-1, 2)
            d, body = _sample_depth(views[ref_frame][ci], ref_body[ci], uv_ref)
            seen = (d > 0) & (body >= 0)
            p_ref = pixel_to_world(cam.K, cam.T_world_cam, uv_ref, np.where(seen, d, np.nan))
            b = np.where(seen, body, 0)
            # p_k = T_world_body(k) @ T_body_world(ref) @ p_ref
            T_body_ref = invert_transform(poses[ref_frame][b])
            p_body = np.einsum("nij,nj->ni", T_body_ref[:, :3, :3], p_ref) + T_body_ref[:, :3, 3]
            pose = poses[:, b]  # (T, N, 4, 4)
            pts = np.einsum("tnij,nj->tni", pose[..., :3, :3], p_body) + pose[..., :3, 3]
            uv, z = world_to_pixel(cam.K, cam.T_world_cam, pts)
            ui = np.clip(np.rint(np.nan_to_num(uv[..., 0], nan=-1)).astype(int), 0, cam.width - 1)
            vi = np.clip(np.rint(np.nan_to_num(uv[..., 1], nan=-1)).astype(int), 0, cam.height - 1)
            inside = (uv[..., 0] > -0.5) & (uv[..., 0] < cam.width - 0.5) & (uv[..., 1] > -0.5)
            inside &= (uv[..., 1] < cam.height - 0.5) & (z > 0)
            rendered = np.stack([views[k][ci][vi[k], ui[k]] for k in range(self.frames)])
            tol = np.maximum(VIS_TOL_M, VIS_TOL_REL * np.nan_to_num(z))
            visible = inside & (np.abs(rendered - z) < tol) & seen[None, :]
            link = np.where(seen, self._link_index[b], -1)
            out[cam.id] = PointTracks(pts.astype(np.float32), uv.astype(np.float32), visible, link)
        return out
