"""The model directory (contracts): ``model.json`` plus the sidecar arrays it names, written atomically.

``MODEL_DIR/model.json``: format ``obik.model/1``; ``sidecar`` names ``keypoints-<version>.npz`` with the
keypoints' reference coordinates ``X`` (N, 3), body ``body`` (N,) (-1 unassigned), ORB ``descriptors`` (N, 32),
``camera`` (N,) index into ``camera_ids``, reference pixel ``uv`` (N, 2); ``reference`` names a folder with the
reference frame of every camera (``<camera_id>_rgb.png``, ``<camera_id>_depth.png``) for estimation from image
sequences; ``figures-<version>.npz`` holds the data behind the paper's figures (complete-linkage matrix, the
dissimilarity matrix sorted by cluster, per-joint singular values). The sidecars are written first and
``model.json`` is replaced last, so a reader sees the old model or the new one, never a mix.

Bodies are numbered in chain order (the base is 0); joints are named ``joint_1`` ... in chain order.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import uuid
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from scipy.cluster import hierarchy
from scipy.spatial.distance import squareform

from services.structure.clustering import sorted_order
from services.structure.estimator import KinematicModel
from services.structure.learn import Learned
from shared.dataset import write_depth, write_rgb
from shared.rig import Camera, camera_dicts
from shared.tracks import Tracks3D

FORMAT = "obik.model/1"


class ModelError(ValueError):
    """A model directory that cannot be read; the message names the problem."""


@dataclass(frozen=True)
class Model:
    doc: dict[str, Any]  # model.json
    kinematics: KinematicModel
    descriptors: np.ndarray  # (N, 32) uint8
    camera: np.ndarray  # (N,) int
    uv: np.ndarray  # (N, 2) reference pixels
    camera_ids: tuple[str, ...]

    @property
    def version(self) -> str:
        return str(self.doc["version"])

    @property
    def joint_names(self) -> list[str]:
        return [j["name"] for j in self.doc["joints"]]

    @property
    def joint_types(self) -> list[str]:
        return [j["type"] for j in self.doc["joints"]]


def new_version() -> str:
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ") + "-" + uuid.uuid4().hex[:6]


def build_model(learned: Learned, tracks: Tracks3D, cameras: list[Camera]) -> Model:
    """The model of a learning result, bodies renumbered in chain order."""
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
    )


def _sidecar_bytes(model: Model) -> bytes:
    buf = io.BytesIO()
    k = model.kinematics
    np.savez_compressed(
        buf,
        X=k.X.astype(np.float32),
        body=k.body.astype(np.int32),
        descriptors=model.descriptors,
        camera=model.camera.astype(np.int16),
        uv=model.uv.astype(np.float32),
        camera_ids=np.array(model.camera_ids, dtype=str),
    )
    return buf.getvalue()


def figures_arrays(learned: Learned) -> dict[str, np.ndarray]:
    """The data behind the paper's figures: complete-linkage matrix, q sorted by cluster, singular values."""
    Z = learned.clustering.linkage
    if Z is None:
        Z = hierarchy.linkage(squareform(learned.q.astype(np.float64), checks=False), method="complete")
    order = sorted_order(learned.clustering.labels)
    return {
        "linkage": Z,
        "q_sorted": learned.q[np.ix_(order, order)].astype(np.float16),
        "q_order": order,
        "labels": learned.clustering.labels,
        "rotation_singular_values": np.array([j.rot_singular for j in learned.chain.joints]).reshape(-1, 3),
        "translation_singular_values": np.array([j.trans_singular for j in learned.chain.joints]).reshape(-1, 3),
    }


def save_model(
    model_dir: Path,
    model: Model,
    reference: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    figures: dict[str, np.ndarray] | None = None,
) -> Model:
    """Write ``model`` into ``model_dir`` atomically (see the module docstring) and return it as written (its
    ``model.json`` naming the sidecars). ``reference``: per camera id the reference frame's RGB (H, W, 3) uint8
    and depth (H, W) uint16 millimetres."""
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    v = model.version
    doc = dict(model.doc)
    doc["sidecar"] = f"keypoints-{v}.npz"
    (model_dir / doc["sidecar"]).write_bytes(_sidecar_bytes(model))
    if reference:
        ref_dir = model_dir / f"reference-{v}"
        ref_dir.mkdir(exist_ok=True)
        for cid, (rgb, depth_mm) in reference.items():
            write_rgb(ref_dir / f"{cid}_rgb.png", rgb)
            write_depth(ref_dir / f"{cid}_depth.png", depth_mm)
        doc["reference"] = ref_dir.name
    if figures:
        doc["figures"] = f"figures-{v}.npz"
        np.savez_compressed(model_dir / doc["figures"], **figures)  # type: ignore[arg-type]
    tmp = model_dir / f".model-{v}.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2))
    os.replace(tmp, model_dir / "model.json")
    keep = {doc["sidecar"], doc.get("reference"), doc.get("figures"), "model.json"}
    for old in model_dir.iterdir():
        if old.name not in keep and old.name.split("-")[0] in ("keypoints", "reference", "figures"):
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    return replace(model, doc=doc)


def model_from_files(doc: dict[str, Any], sidecar: bytes) -> Model:
    """A model from its ``model.json`` content and sidecar bytes; raises :class:`ModelError`."""
    if doc.get("format") != FORMAT:
        raise ModelError(f"not an obik model: format {doc.get('format')!r}, expected {FORMAT!r}")
    try:
        with np.load(io.BytesIO(sidecar), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        joints = doc["joints"]
        kin = KinematicModel(
            X=arrays["X"].astype(np.float64),
            body=arrays["body"].astype(int),
            base=int(doc["chain"][0]),
            joint_types=[j["type"] for j in joints],
            parents=[int(j["parent"]) for j in joints],
            children=[int(j["child"]) for j in joints],
            axes=np.array([j["axis"] for j in joints], float).reshape(-1, 3),
            points=np.array([j["point"] if j["point"] is not None else [0.0, 0.0, 0.0] for j in joints], float).reshape(
                -1, 3
            ),
        )
    except (KeyError, ValueError, TypeError, OSError) as exc:
        raise ModelError(f"invalid model: {exc}") from exc
    ids = tuple(str(x) for x in arrays.get("camera_ids", np.array([], str)))
    return Model(doc, kin, arrays["descriptors"], arrays["camera"].astype(int), arrays["uv"], ids)


def load_model(model_dir: Path) -> Model:
    model_dir = Path(model_dir)
    try:
        doc = json.loads((model_dir / "model.json").read_text())
        sidecar = (model_dir / doc["sidecar"]).read_bytes()
    except FileNotFoundError as exc:
        raise ModelError(f"no model in {model_dir}: {exc.filename} is missing") from exc
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ModelError(f"invalid model.json in {model_dir}: {exc}") from exc
    return model_from_files(doc, sidecar)


def sidecar_bytes(model_dir: Path, model: Model) -> bytes:
    return (Path(model_dir) / model.doc["sidecar"]).read_bytes()
