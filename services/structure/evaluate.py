"""Learned structure against ground truth: cluster purity, body-to-link mapping, axis errors and joint-value
errors, with the true link of each track given (the simulator's ground-truth point tracks provide it)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.geometry import angle_between


@dataclass(frozen=True)
class JointTruth:
    name: str
    type: str
    child_link: str
    axis: np.ndarray
    anchor: np.ndarray
    values: np.ndarray  # (T,) relative to the reference frame


def truth_from_ground_truth(doc: dict[str, Any], ref_frame: int = 0, frames: range | None = None) -> list[JointTruth]:
    """Per joint of ``ground_truth.json``: its child link, axis and values relative to ``ref_frame``."""
    q = np.asarray(doc["qpos"], float)
    if frames is not None:
        q = q[frames.start : frames.stop]
    links = dict(zip(doc["bodies"], doc["links"], strict=True))
    return [
        JointTruth(
            j["name"],
            j["type"],
            links[j["child_body"]],
            np.asarray(j["axis_world"]),
            np.asarray(j["anchor_world"]),
            q[:, i] - q[ref_frame, i],
        )
        for i, j in enumerate(doc["joints"])
    ]


TRUTH_KEYS = ("truth_names", "truth_types", "truth_axes", "truth_anchors", "truth_values")


def truth_arrays(truths: list[JointTruth]) -> dict[str, np.ndarray]:
    """``truths`` as the arrays a model's figures keep (``TRUTH_KEYS``), values (T, J)."""
    return dict(
        zip(
            TRUTH_KEYS,
            (
                np.array([t.name for t in truths], str),
                np.array([t.type for t in truths], str),
                np.array([t.axis for t in truths], float).reshape(-1, 3),
                np.array([t.anchor for t in truths], float).reshape(-1, 3),
                np.stack([t.values for t in truths], 1).astype(np.float32),
            ),
            strict=True,
        )
    )


def truths_of_run(
    names: list[str], types: list[str], values: np.ndarray, axes: np.ndarray, anchors: np.ndarray, reference: int
) -> list[JointTruth]:
    """A simulated run's joints (values (T, J) over its frames; axes and anchors (J, 3) at frame ``reference``)
    over the frames from ``reference`` on, relative to it: what a model learned from that run stands for."""
    q = np.asarray(values, float)[reference:]
    return [
        JointTruth(n, t, "", np.asarray(axes[i], float), np.asarray(anchors[i], float), q[:, i] - q[0, i])
        for i, (n, t) in enumerate(zip(names, types, strict=True))
    ]


def truths_of_arrays(arrays: Mapping[str, np.ndarray]) -> list[JointTruth]:
    """The inverse of :func:`truth_arrays` (no child links); empty where the arrays hold no ground truth."""
    if not all(k in arrays for k in TRUTH_KEYS):
        return []
    names, types, axes, anchors, values = (np.asarray(arrays[k]) for k in TRUTH_KEYS)
    return [
        JointTruth(str(n), str(t), "", axes[i], anchors[i], values[:, i].astype(float))
        for i, (n, t) in enumerate(zip(names, types, strict=True))
    ]


def body_links(labels: np.ndarray, true_link: np.ndarray, names: list[str]) -> tuple[dict[int, str], float]:
    """The majority true link of each learned body, and the purity (share of assigned tracks on their body's
    majority link)."""
    mapping, agree, total = {}, 0, 0
    for b in np.unique(labels[labels >= 0]):
        links, counts = np.unique(true_link[labels == b], return_counts=True)
        k = int(np.argmax(counts))
        mapping[int(b)] = names[links[k]] if links[k] >= 0 else "none"
        agree += int(counts[k])
        total += int(counts.sum())
    return mapping, agree / max(total, 1)


def aligned(values_truth: np.ndarray, values_learned: np.ndarray) -> np.ndarray:
    """The learned joint values (T,) with the learned axis sign turned to the truth's."""
    sign = 1.0 if np.nansum(values_truth * values_learned) >= 0 else -1.0
    return sign * values_learned


def value_error(values_truth: np.ndarray, values_learned: np.ndarray) -> np.ndarray:
    """Absolute joint errors (T,) after aligning the learned axis sign with the truth (NaN where not estimated)."""
    return np.abs(aligned(values_truth, values_learned) - values_truth)


def compare_joints(
    joints: list[dict[str, Any]], body_link: dict[int, str], truths: list[JointTruth], values: np.ndarray
) -> list[dict[str, Any]]:
    """Per learned joint (model.json shape, chain order): the true joint it stands for (by child link), the
    axis error (deg), the point-to-axis distance (mm) and the joint-value errors of ``values`` (T, J)."""
    by_child = {t.child_link: t for t in truths}
    out = []
    for i, j in enumerate(joints):
        t = by_child.get(body_link.get(j["child"], ""))
        if t is None:
            out.append({"joint": i, "truth": None})
            continue
        axis_err = np.degrees(angle_between(t.axis, j["axis"], undirected=True))
        row: dict[str, Any] = {
            "joint": i,
            "truth": t.name,
            "type_ok": j["type"] == t.type,
            "axis_error_deg": float(axis_err),
        }
        if j["type"] == "revolute" and j.get("point") is not None:
            d = np.asarray(j["point"]) - t.anchor
            row["axis_offset_mm"] = float(np.linalg.norm(d - np.dot(d, t.axis) * t.axis) * 1000)
        err = value_error(t.values, values[:, i])
        scale = np.degrees(1.0) if t.type == "revolute" else 1000.0
        row["value_error_median"] = float(np.nanmedian(err) * scale)
        row["value_error_p95"] = float(np.nanpercentile(err, 95) * scale)
        row["value_unit"] = "deg" if t.type == "revolute" else "mm"
        out.append(row)
    return out


def match_by_geometry(joints: list[dict[str, Any]], truths: list[JointTruth]) -> dict[int, JointTruth]:
    """Learned joint index -> the true joint it stands for, without track labels: a one-to-one assignment
    minimising the axis angle (degrees) plus the distance (centimetres) of the learned axis point from the true
    axis (prismatic joints: the angle alone). Both sets must be at the same reference configuration."""
    from scipy.optimize import linear_sum_assignment

    cost = np.full((len(joints), len(truths)), 1e6)
    for i, j in enumerate(joints):
        for k, t in enumerate(truths):
            if j["type"] != t.type:
                continue
            c = np.degrees(angle_between(t.axis, j["axis"], undirected=True))
            if j["type"] == "revolute" and j.get("point") is not None:
                d = np.asarray(j["point"]) - t.anchor
                c += 100 * np.linalg.norm(d - np.dot(d, t.axis) * t.axis)
            cost[i, k] = c
    rows, cols = linear_sum_assignment(cost)
    return {int(r): truths[c] for r, c in zip(rows, cols, strict=True) if cost[r, c] < 1e6}
