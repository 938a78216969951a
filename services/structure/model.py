"""A learning result as a model (:mod:`services.structure.store` reads and writes it): bodies numbered in chain
order (the base is 0), joints named ``joint_1`` ... in chain order, and the data behind the paper's figures."""

from __future__ import annotations

import uuid
from collections.abc import Mapping
from datetime import UTC, datetime

import numpy as np
from scipy.cluster import hierarchy

from services.structure.clustering import condensed, sorted_order
from services.structure.kinematics import KinematicModel
from services.structure.learn import Learned
from services.structure.model_codec import FORMAT, Model, reference_pngs
from shared.rig import Camera, camera_dicts
from shared.tracks import Tracks3D

SORT_ROWS = 512  # rows of q sorted by cluster at a time


def new_version() -> str:
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ") + "-" + uuid.uuid4().hex[:6]


def build_model(
    learned: Learned,
    tracks: Tracks3D,
    cameras: list[Camera],
    reference: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Model:
    """The model of a learning result, bodies renumbered in chain order. ``reference``: per camera id the
    reference frame's RGB (H, W, 3) uint8 and depth (H, W) uint16 millimetres (what estimating from images
    follows the keypoints from)."""
    chain = learned.chain
    order = chain.order + chain.unconnected
    new_id = {old: new for new, old in enumerate(order)}
    body = np.array([new_id.get(int(b), -1) if b >= 0 else -1 for b in learned.labels])
    values = learned.joint_values
    joints = []
    for i, j in enumerate(chain.joints):
        v = values[:, i]
        joints.append(
            {
                "name": f"joint_{i + 1}",
                "type": j.type,
                "parent": new_id[j.parent],
                "child": new_id[j.child],
                "axis": [float(x) for x in learned.kinematics.axes[i]],
                "point": None if j.type != "revolute" else [float(x) for x in learned.kinematics.points[i]],
                "range": [float(np.nanmin(v)), float(np.nanmax(v))] if np.isfinite(v).any() else [0.0, 0.0],
                "fit": {
                    "residual_mm": j.residual * 1000,
                    "noise_mm": j.noise * 1000,
                    "rotation_singular_values": j.rot_singular.tolist(),
                    "translation_singular_values": j.trans_singular.tolist(),
                    "rotation_dof": j.rot_dof,
                    "translation_dof": j.trans_dof,
                },
            }
        )
    version = new_version()
    doc = {
        "format": FORMAT,
        "version": version,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "reference_frame": learned.config.reference_frame,
        "bodies": [
            {"id": new_id[b], "stationary": bool(learned.stationary[b]), "keypoints": int((learned.labels == b).sum())}
            for b in order
        ],
        "joints": joints,
        "chain": [new_id[b] for b in chain.order],
        "cameras": camera_dicts(cameras),
        "clustering": {
            "method": learned.clustering.method,
            "gamma": learned.clustering.gamma,
            "clusters": learned.clustering.clusters,
            "unassigned": learned.clustering.unassigned,
            "threshold": learned.clustering.threshold,
        },
        "noise": {"source": learned.noise.source, "median_sigma_mm": float(np.median(learned.noise.sigma) * 1000)},
        "unconnected_bodies": [new_id[b] for b in chain.unconnected],
        "diagnostics": [d.doc(new_id) for d in learned.diagnostics],
        "frames": tracks.frames,
    }
    k = learned.kinematics
    kin = KinematicModel(
        X=k.X,
        body=body,
        base=0,
        joint_types=k.joint_types,
        parents=[new_id[p] for p in k.parents],
        children=[new_id[c] for c in k.children],
        axes=k.axes,
        points=k.points,
    )
    return Model(
        doc,
        kin,
        tracks.descriptors,
        tracks.camera.astype(int),
        tracks.uv[learned.config.reference_frame],
        tracks.camera_ids,
        reference_pngs(reference or {}),
    )


def figures_arrays(learned: Learned) -> dict[str, np.ndarray]:
    """The data behind the paper's figures: complete-linkage matrix, q sorted by cluster, singular values, and
    the learned joint values over the learning frames (T, J)."""
    Z = learned.clustering.linkage
    if Z is None:
        Z = hierarchy.linkage(condensed(learned.q), method="complete")
    order = sorted_order(learned.clustering.labels)
    q_sorted = np.empty(learned.q.shape, np.float16)
    for start in range(0, len(order), SORT_ROWS):  # by blocks of rows: no float32 copy of the whole matrix
        rows = order[start : start + SORT_ROWS]
        q_sorted[start : start + len(rows)] = learned.q[rows][:, order]
    return {
        "linkage": Z,
        "q_sorted": q_sorted,
        "q_order": order,
        "labels": learned.clustering.labels,
        "rotation_singular_values": np.array([j.rot_singular for j in learned.chain.joints]).reshape(-1, 3),
        "translation_singular_values": np.array([j.trans_singular for j in learned.chain.joints]).reshape(-1, 3),
        "joint_values": learned.joint_values.astype(np.float32),
    }
