"""Pure helpers of ``bench.zoo``: a learned model against the simulator's truth (is it exactly right, and if not,
what is wrong), and one row per mechanism from its runs.

A model is exactly right when it has one body per true link (each body's keypoints mostly on its own link, no
link without a body), every true joint is learned once, of its type, between the bodies of its parent and child
links (so the chain or tree is the true one), and no body is left unconnected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.structure import evaluate as ev


@dataclass(frozen=True)
class TrueJoint:
    """A joint of the mechanism: ``type`` revolute or prismatic, between two links (names of the simulator's
    rigid groups)."""

    name: str
    type: str
    parent_link: str
    child_link: str


def true_joints(doc: dict[str, Any]) -> list[TrueJoint]:
    """The joints of a ``ground_truth.json`` document, with the links they join."""
    links = dict(zip(doc["bodies"], doc["links"], strict=True))
    return [TrueJoint(j["name"], j["type"], links[j["parent_body"]], links[j["child_body"]]) for j in doc["joints"]]


def body_links(labels: np.ndarray, true_link: np.ndarray, link_names: list[str]) -> dict[int, str]:
    """The majority true link of each learned body (``labels`` (N,) body of each track, -1 unassigned;
    ``true_link`` (N,) index into ``link_names``, -1 where a track's pixel saw nothing: its link is "none")."""
    return ev.body_links(labels, true_link, link_names)[0]


def problems(
    doc: dict[str, Any], labels: np.ndarray, true_link: np.ndarray, link_names: list[str], truths: list[TrueJoint]
) -> list[str]:
    """What is wrong with the model ``doc`` (model.json: bodies, joints with parent and child body ids,
    unconnected_bodies), one phrase each; empty when it is exactly right (module docstring). ``labels`` (N,):
    the model's body of each track; ``true_link`` (N,): each track's true link index."""
    mapping = body_links(labels, true_link, link_names)
    out = []
    if len(doc["bodies"]) != len(link_names):
        out.append(f"{len(doc['bodies'])} bodies for {len(link_names)} links")
    for li, link in enumerate(link_names):
        owners = sorted(b for b, name in mapping.items() if name == link)
        if len(owners) > 1:
            out.append(f"link {link} split into bodies {owners}")
        if owners:
            continue
        on = labels[(true_link == li) & (labels >= 0)]
        if not (true_link == li).any():
            out.append(f"link {link} got no tracks")
        elif len(on) == 0:
            out.append(f"link {link}: its {int((true_link == li).sum())} tracks left unassigned")
        else:
            b = int(np.bincount(on).argmax())
            out.append(f"link {link} merged into body {b} ({mapping.get(b, 'none')})")
    for b, name in sorted(mapping.items()):
        if name == "none":
            out.append(f"body {b} stands for no link")
    learned = [(j, mapping.get(j["parent"]), mapping.get(j["child"])) for j in doc["joints"]]
    for t in truths:
        found = [(j, parent) for j, parent, child in learned if child == t.child_link and parent != child]
        if not found:
            out.append(f"joint {t.name} ({t.type}) missing")
            continue
        j, parent = found[0]
        if j["type"] != t.type:
            out.append(f"joint {t.name} learned as {j['type']}, not {t.type}")
        if parent != t.parent_link:
            out.append(f"joint {t.name} hangs from {parent}, not {t.parent_link}")
    true_children = {t.child_link for t in truths}
    for j, parent, child in learned:
        if parent == child:  # two bodies of one link, joined by a joint the mechanism does not have
            out.append(f"extra {j['type']} joint {j['name']} within {child} (bodies {j['parent']}, {j['child']})")
        elif child not in true_children:
            out.append(f"extra {j['type']} joint {j['name']} to {child}")
    if doc.get("unconnected_bodies"):
        out.append(f"bodies {doc['unconnected_bodies']} unconnected")
    return out


def axis_errors(doc: dict[str, Any], mapping: dict[int, str], truths: list[ev.JointTruth]) -> dict[str, float]:
    """Axis error (deg) of each true joint that a learned joint of its type stands for (by child link)."""
    by_child = {t.child_link: t for t in truths}
    out: dict[str, float] = {}
    for j in doc["joints"]:
        t = by_child.get(mapping.get(j["child"], ""))
        if t is not None and t.type == j["type"] and t.name not in out:
            out[t.name] = float(np.degrees(ev.angle_between(t.axis, j["axis"], undirected=True)))
    return out


def value_errors(
    doc: dict[str, Any], mapping: dict[int, str], truths: list[ev.JointTruth], positions: np.ndarray
) -> dict[str, np.ndarray]:
    """Per true joint that a learned joint of its type stands for: the errors (F,) of ``positions`` (F, J), in
    degrees (revolute) or millimetres (prismatic), NaN where a frame was not estimated."""
    by_child = {t.child_link: t for t in truths}
    out: dict[str, np.ndarray] = {}
    for i, j in enumerate(doc["joints"]):
        t = by_child.get(mapping.get(j["child"], ""))
        if t is not None and t.type == j["type"] and t.name not in out:
            scale = np.degrees(1.0) if t.type == "revolute" else 1000.0
            out[t.name] = ev.value_error(t.values, positions[:, i]) * scale
    return out


def _stat(values: list[float], how: str) -> float | None:
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if len(v) == 0:
        return None
    return float(v.max() if how == "max" else np.median(v) if how == "median" else np.percentile(v, 95))


def mechanism_row(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row from a mechanism's runs (``bench.zoo``'s run records: seed, exactly_right, bodies, links,
    problems, error, axis_error_deg, held_out {joint: {type, errors}}, wall_s)."""
    row: dict[str, Any] = {
        "runs": len(runs),
        "exactly_right": sum(bool(r.get("exactly_right")) for r in runs),
        "bodies": [r.get("bodies") for r in runs],
        "links": next((r["links"] for r in runs if "links" in r), None),
    }
    for kind, unit in (("revolute", "deg"), ("prismatic", "mm")):
        axis = [e for r in runs for name, e in r.get("axis_error_deg", {}).items() if r["types"][name] == kind]
        held = [x for r in runs for h in r.get("held_out", {}).values() if h["type"] == kind for x in h["errors"]]
        row[f"{kind}_axis_error_deg_max"] = _stat(axis, "max")
        row[f"{kind}_held_out_{unit}_median"] = _stat(held, "median")
        row[f"{kind}_held_out_{unit}_p95"] = _stat(held, "p95")
        row[f"{kind}_held_out_not_estimated_share"] = float(np.mean(np.isnan(held))) if held else None
    row["wall_s_per_run"] = float(np.median([r["wall_s"] for r in runs]))
    row["failures"] = [
        f"seed {r['seed']}: " + (r["error"] if r.get("error") else "; ".join(r["problems"])) + _said(r)
        for r in runs
        if not r.get("exactly_right")
    ]
    row["wrong_runs_with_unseen_surface"] = sum(
        1 for r in runs if not r.get("exactly_right") and r.get("unseen_surfaces")
    )
    row["right_runs_with_unseen_surface"] = sum(1 for r in runs if r.get("exactly_right") and r.get("unseen_surfaces"))
    return row


def _said(run: dict[str, Any]) -> str:
    """What the learn said of a wrong run's missing links: the surfaces its depth check found unexplained."""
    n = run.get("unseen_surfaces", 0)
    return f" (said: {n} unseen surface{'s' if n > 1 else ''})" if n else ""


def _cell(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(rows: dict[str, dict[str, Any]]) -> str:
    """The rows as a markdown table (columns: runs exactly right, learned bodies per seed / true links, axis
    errors, held-out errors, seconds per run), the failures listed under it."""
    head = [
        "mechanism",
        "exactly right",
        "bodies (per seed) / links",
        "rev. axis max deg",
        "pri. axis max deg",
        "held-out rev. deg median / p95",
        "held-out pri. mm median / p95",
        "s / run",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in rows.items():
        bodies = ",".join("x" if b is None else str(b) for b in r["bodies"])
        cells = [
            name,
            f"{r['exactly_right']}/{r['runs']}",
            f"{bodies} / {r['links'] if r['links'] is not None else '?'}",
            _cell(r["revolute_axis_error_deg_max"]),
            _cell(r["prismatic_axis_error_deg_max"]),
            f"{_cell(r['revolute_held_out_deg_median'])} / {_cell(r['revolute_held_out_deg_p95'])}",
            f"{_cell(r['prismatic_held_out_mm_median'])} / {_cell(r['prismatic_held_out_mm_p95'])}",
            _cell(r["wall_s_per_run"], 0),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    failures = [f"- {name}, {f}" for name, r in rows.items() for f in r["failures"]]
    return "\n".join(lines + (["", "Failures:", *failures] if failures else []))
