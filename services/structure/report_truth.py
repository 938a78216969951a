"""The report's joints against ground truth, where the learning recording was simulated (``obik learn`` keeps
the simulator's joint values beside the model's figures): each learned joint matched to the true joint it stands
for by its axis (:func:`services.structure.evaluate.match_by_geometry`), its values over the learning frames
beside the truth's (the learned sign turned to the truth's), and the errors."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.structure.evaluate import aligned, match_by_geometry, truths_of_arrays

MAX_PANELS = 8


@dataclass(frozen=True)
class AgainstTruth:
    joint: str
    truth: str
    unit: str  # deg | mm
    median: float  # absolute error over the learning frames, in ``unit``
    p95: float
    learned: np.ndarray  # (T,) in ``unit``, sign turned to the truth's
    true: np.ndarray  # (T,) in ``unit``, relative to the reference frame


def against_truth(joints: list[dict[str, Any]], figures: Mapping[str, np.ndarray]) -> list[AgainstTruth]:
    """Per learned joint (``model.json`` shape, chain order) that has a true counterpart: its values
    (``figures["joint_values"]``, (T, J)) against the truth's kept in ``figures``; empty without ground truth."""
    truths = truths_of_arrays(figures)
    values = np.asarray(figures.get("joint_values", np.zeros((0, 0))), float)
    if not truths or values.ndim != 2 or values.shape[1] != len(joints) or len(values) != len(truths[0].values):
        return []
    out = []
    for i, t in sorted(match_by_geometry(joints, truths).items()):
        scale, unit = (np.degrees(1.0), "deg") if t.type == "revolute" else (1000.0, "mm")
        learned, true = aligned(t.values, values[:, i]) * scale, t.values * scale
        err = np.abs(learned - true)
        median, p95 = float(np.nanmedian(err)), float(np.nanpercentile(err, 95))
        out.append(AgainstTruth(joints[i]["name"], t.name, unit, median, p95, learned, true))
    return out


def plot(rows: list[AgainstTruth], figure: Any) -> Any:
    """A matplotlib figure: per joint (up to ``MAX_PANELS``), the learned values and the truth over the frames."""
    shown = rows[:MAX_PANELS]
    cols = min(2, len(shown))
    nrows = -(-len(shown) // cols)
    fig = figure(figsize=(6 * cols, 2.2 * nrows + 0.4), layout="constrained")
    fig.suptitle("joint values over the learning frames: learned (solid) and ground truth (dashed)")
    axes = np.atleast_1d(fig.subplots(nrows, cols, squeeze=False).ravel())
    for ax, row in zip(axes, shown, strict=False):
        ax.plot(row.learned, linewidth=1.2, label="learned")
        ax.plot(row.true, "--", linewidth=1.0, label="truth")
        ax.set_title(f"{row.joint} ~ {row.truth}: error median {row.median:.2f} {row.unit}", fontsize=9)
        ax.set_ylabel(row.unit)
    for ax in axes[len(shown) :]:
        ax.axis("off")
    axes[0].legend(fontsize=7)
    return fig
