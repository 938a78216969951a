"""A learned model in memory and its bytes: the :class:`Model` (``model.json``'s content, the keypoints' arrays
and the reference frame's PNGs), the keypoints sidecar (``.npz``: ``X`` (N, 3) world metres of each keypoint at the
reference frame, ``body`` (N,) (-1 unassigned), ORB ``descriptors`` (N, 32) uint8, ``camera`` (N,) index into
``camera_ids`` (-1 unknown), reference pixel ``uv`` (N, 2)), the bus form (:class:`~shared.messages.ModelMessage`),
and :func:`decode_model`, which validates all of it. :mod:`services.structure.store` keeps models on disk."""

from __future__ import annotations

import io
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from services.structure.kinematics import KinematicModel
from shared.dataset import PNG_SIGNATURE
from shared.messages import InvalidName, ModelMessage, check_name
from shared.rig import RigError, cameras_from_dicts

FORMAT = "obik.model/1"
JOINT_TYPES = ("revolute", "prismatic")


class ModelError(ValueError):
    """A model that cannot be read or is not valid; the message names the problem."""


@dataclass(frozen=True)
class Model:
    """A learned model: ``doc`` is ``model.json``; the arrays are the keypoints' (N of them); ``reference`` the
    reference frame's PNG files by name (``<camera_id>_rgb``, ``<camera_id>_depth``), empty when learned from
    tracks alone."""

    doc: dict[str, Any]
    kinematics: KinematicModel
    descriptors: np.ndarray  # (N, 32) uint8
    camera: np.ndarray  # (N,) int
    uv: np.ndarray  # (N, 2) reference pixels
    camera_ids: tuple[str, ...]
    reference: Mapping[str, bytes] = field(default_factory=dict)

    @property
    def version(self) -> str:
        return str(self.doc["version"])

    @property
    def joint_names(self) -> list[str]:
        return [j["name"] for j in self.doc["joints"]]

    @property
    def joint_types(self) -> list[str]:
        return [j["type"] for j in self.doc["joints"]]

    def reference_rgb(self, camera_id: str) -> np.ndarray | None:
        """Camera ``camera_id``'s reference frame (H, W, 3) uint8 RGB, None where the model has none."""
        png = self.reference.get(f"{camera_id}_rgb")
        img = None if png is None else cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def reference_depth_mm(self, camera_id: str) -> np.ndarray | None:
        """Camera ``camera_id``'s reference depth (H, W) uint16 millimetres, None where the model has none."""
        png = self.reference.get(f"{camera_id}_depth")
        img = None if png is None else cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        return img if img is not None and img.dtype == np.uint16 and img.ndim == 2 else None


def reference_pngs(frames: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, bytes]:
    """PNG files of a reference frame: per camera id its RGB (H, W, 3) uint8 and depth (H, W) uint16 mm."""
    out = {}
    for cid, (rgb, depth_mm) in frames.items():
        out[f"{cid}_rgb"] = _png(cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        out[f"{cid}_depth"] = _png(np.ascontiguousarray(depth_mm, np.uint16))
    return out


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ModelError("cannot encode a reference image as PNG")
    return buf.tobytes()


def encode_sidecar(model: Model) -> bytes:
    """The bytes of the keypoints sidecar (``.npz``) of ``model``."""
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


def _vector(value: Any, what: str, unit: bool = False) -> np.ndarray:
    try:
        v = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{what}: expected 3 numbers, got {value!r}") from exc
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ModelError(f"{what}: expected 3 finite numbers, got {value!r}")
    if unit and abs(np.linalg.norm(v) - 1.0) > 1e-3:
        raise ModelError(f"{what}: expected a unit vector, its norm is {np.linalg.norm(v):.4g}")
    return v


def _kinematics(doc: dict[str, Any], X: np.ndarray, body: np.ndarray) -> KinematicModel:
    """The kinematic model ``doc`` describes, every reference checked: body ids, joints that hang off the base
    or an earlier joint's child, unit axes, finite points."""
    bodies = doc["bodies"]
    ids = [b["id"] for b in bodies]
    if ids != list(range(len(ids))) or not ids:
        raise ModelError(f"bodies must be numbered 0, 1, ... in order, got {ids}")
    chain = doc["chain"]
    if not isinstance(chain, list) or not chain or any(not isinstance(b, int) or b not in ids for b in chain):
        raise ModelError(f"chain must list body ids, base first, got {chain!r}")
    reached, types, parents, children, axes, points = {chain[0]}, [], [], [], [], []
    for i, j in enumerate(doc["joints"]):
        if j["type"] not in JOINT_TYPES:
            raise ModelError(f"joint {i}: type {j['type']!r} is not one of {JOINT_TYPES}")
        parent, child = j["parent"], j["child"]
        if not (isinstance(parent, int) and isinstance(child, int)) or parent not in reached or child in reached:
            raise ModelError(f"joint {i}: parent {parent!r} -> child {child!r} does not extend the chain")
        if child not in ids:
            raise ModelError(f"joint {i}: child {child!r} is not a body")
        reached.add(child)
        axes.append(_vector(j["axis"], f"joint {i} axis", unit=True))
        revolute = j["type"] == "revolute"
        points.append(_vector(j["point"], f"joint {i} point") if revolute else np.zeros(3))
        types.append(j["type"])
        parents.append(parent)
        children.append(child)
    if (body >= len(ids)).any() or (body < -1).any():
        raise ModelError(f"keypoint bodies must be -1 or a body id below {len(ids)}")
    return KinematicModel(
        X=X,
        body=body,
        base=chain[0],
        joint_types=types,
        parents=parents,
        children=children,
        axes=np.array(axes, float).reshape(-1, 3),
        points=np.array(points, float).reshape(-1, 3),
    )


def _arrays(sidecar: bytes) -> dict[str, np.ndarray]:
    if not sidecar:
        raise ModelError("the keypoints sidecar is empty")
    try:
        with np.load(io.BytesIO(sidecar), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # np.load raises anything from EOFError to zipfile's BadZipFile on bad bytes
        raise ModelError(f"the keypoints sidecar is not a valid .npz: {type(exc).__name__}: {exc}") from exc
    missing = {"X", "body", "descriptors", "camera", "uv"} - set(arrays)
    if missing:
        raise ModelError(f"the keypoints sidecar lacks {', '.join(sorted(missing))}")
    n = len(arrays["X"])
    shapes = {"X": (n, 3), "body": (n,), "descriptors": (n, 32), "camera": (n,), "uv": (n, 2)}
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ModelError(f"sidecar array {name} is {arrays[name].shape}, expected {shape} for {n} keypoints")
    if not np.isfinite(arrays["X"][arrays["body"] >= 0]).all():
        raise ModelError("sidecar array X has non-finite coordinates of keypoints on a body")
    return arrays


def decode_model(doc: Any, sidecar: bytes, reference: Mapping[str, bytes] | None = None) -> Model:
    """A model from its ``model.json`` content, sidecar bytes and reference PNGs, validated completely (names,
    shapes and lengths, body and camera references, the chain, axes); raises :class:`ModelError`."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ModelError(f"not an obik model: format {got!r}, expected {FORMAT!r}")
    arrays = _arrays(sidecar)
    try:
        check_name("model version", doc.get("version"))
        kin = _kinematics(doc, arrays["X"].astype(np.float64), arrays["body"].astype(int))
        ids = tuple(check_name("camera id", str(x)) for x in arrays.get("camera_ids", np.array([], str)))
        if doc.get("cameras"):
            listed = [c.id for c in cameras_from_dicts(doc["cameras"])]
            if set(ids) - set(listed):
                raise ModelError(f"the keypoints' cameras {sorted(set(ids) - set(listed))} are not in cameras")
    except (KeyError, TypeError, InvalidName, RigError) as exc:
        raise ModelError(f"invalid model: {type(exc).__name__}: {exc}") from exc
    camera = arrays["camera"].astype(int)
    if len(camera) and (camera.min() < -1 or camera.max() >= max(len(ids), 1)):
        raise ModelError(f"keypoint cameras must index the {len(ids)} camera ids (-1: unknown)")
    reference = dict(reference or {})
    for name, png in reference.items():
        cid, _, kind = name.rpartition("_")
        if cid not in ids or kind not in ("rgb", "depth"):
            raise ModelError(f"reference image {name!r} is not <camera_id>_rgb or _depth of the model's cameras")
        if not png.startswith(PNG_SIGNATURE):
            raise ModelError(f"reference image {name!r} is not a PNG")
    return Model(dict(doc), kin, arrays["descriptors"], camera, arrays["uv"], ids, reference)


def model_message(model: Model) -> ModelMessage:
    """The bus form of a model: ``model.json``, its sidecar's bytes and its reference PNGs."""
    return ModelMessage(model=model.doc, sidecar=encode_sidecar(model), reference=dict(model.reference))


def from_message(message: ModelMessage) -> Model:
    """The model a :class:`ModelMessage` carries, validated (:func:`decode_model`)."""
    return decode_model(dict(message.model), message.sidecar, message.reference)


def worse_than(new: Model, current: Model) -> str | None:
    """Why ``new`` is a worse model than ``current`` (fewer joints or bodies, or a joint fit residual on its own
    data over 1.5 times the current's), None when it is not."""
    jn, jc = len(new.doc["joints"]), len(current.doc["joints"])
    if jn < jc:
        return f"it has {jn} joints, the current model {jc}"
    bn, bc = len(new.doc["bodies"]), len(current.doc["bodies"])
    if jn == jc and bn < bc:
        return f"it has {bn} bodies, the current model {bc}"
    rn, rc = _residual_mm(new), _residual_mm(current)
    if jn == jc and rn is not None and rc is not None and rn > 1.5 * rc + 0.1:
        return f"its joints fit with {rn:.2f} mm residual (median), the current model's with {rc:.2f} mm"
    return None


def _residual_mm(model: Model) -> float | None:
    values = [j["fit"]["residual_mm"] for j in model.doc["joints"] if "fit" in j]
    return float(np.median(values)) if values else None
