"""What a learn could not see, said with its evidence (``model.json``'s ``diagnostics``, ``obik learn``'s summary).

- ``no_single_joint``: a body that moves against the chain but that no revolute or prismatic joint attaches (it
  moves with more than one degree of freedom against every chain body: two links learned as one, or a link
  whose own body was not found); its best fit, the degrees of freedom and the residuals of every model.
- ``weakly_excited``: a joint whose child moves against its parent by less than ``WEAK`` times what the joint
  test tells from noise: found, but its axis and values rest on little motion.
- ``merged``: clusters that moved and were joined as one rigid body, with their relative motion and the limit
  it stayed within (a joint that barely moved would be merged this way).
- ``dropped``: clusters that could not be posed (too few keypoints seen in the reference frame, or on a line),
  bodies whose keypoints mostly moved with other bodies once the chain was known (``THIN``), and small bodies at
  the end of the chain on a weakly excited joint (``UNSURE``: :func:`unsure_leaves`).
- ``world_base``: no body stood still, so the chain hangs from the world of the calibrated cameras, a base without
  keypoints (:func:`services.structure.world.with_base`).
- ``unseen_surface``: a surface the depth images show moving as no learned body does (a link the keypoints
  missed, or one merged into the body that best explains it: :mod:`services.structure.depth_check`), where it is
  seen, how large it is and how many tracks start on it.
Body ids are the learner's (:class:`services.structure.learn.Learned`'s); the model renumbers them, in the
messages too (they name bodies as ``{0}``, ``{1}``: ``bodies`` in order).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from services.structure.joints import JointFit

WEAK = 3.0  # a joint's child moving less than this many times the rigid limit is weakly excited, ...
# ... unless a revolute joint turns it by TURNED radians RMS and it moves against every other body at least APART
# times as much as against its parent: a small link turned far is excited, however few millimetres it moves
TURNED, APART = 0.2, 1.5
COAXIAL_RAD, COAXIAL_M = np.radians(5.0), 0.01  # two revolute axes this near in direction and line are one
THIN = "a body whose keypoints mostly moved with other bodies once the chain was known"
STRAY = "a small body that no single joint joins to the chain: a mix of links' points, or points tracked astray"
UNSURE = (
    f"a small body at the end of the chain, whose joint moved it less than {WEAK:g} times the motion that noise"
    " alone gives, or fits its motion only beyond the noise: a joint not told from noise, or a mix of two links'"
    " points"
)


@dataclass(frozen=True)
class Diagnostic:
    kind: str  # no_single_joint | weakly_excited | merged | dropped | world_base | unseen_surface
    bodies: tuple[int, ...]  # learner body ids (for ``merged``: the merged body; ``dropped``: none)
    message: str  # names bodies as {0}, {1}, ...: ``bodies`` in order
    evidence: dict[str, float | int | str | None] = field(default_factory=dict)  # millimetres where a length

    def text(self, body_id: dict[int, int] | None = None) -> str:
        """The message, its bodies numbered by ``body_id`` (learner id -> model id; default: the learner's)."""
        return self.message.format(*((body_id or {}).get(b, b) for b in self.bodies))

    def doc(self, body_id: dict[int, int]) -> dict:
        """The JSON form, bodies renumbered by ``body_id`` (learner id -> model id)."""
        return {
            "kind": self.kind,
            "bodies": [body_id.get(b, b) for b in self.bodies],
            "message": self.text(body_id),
            "evidence": self.evidence
            | ({"parent": body_id.get(p, p)} if isinstance(p := self.evidence.get("parent"), int) else {}),
        }


def _mm(x: float) -> float | None:
    """Metres as millimetres (3 decimals); None where not finite (JSON has no NaN)."""
    return round(float(x) * 1000, 3) if np.isfinite(x) else None


def _shown(x: float | None) -> str:
    return "?" if x is None else f"{x:.2f}"


def _evidence(fit: JointFit) -> dict[str, float | int | str | None]:
    return {
        "parent": fit.parent,
        "rigid_residual_mm": _mm(fit.residuals.get("rigid", np.nan)),
        "revolute_residual_mm": _mm(fit.residuals.get("revolute", np.nan)),
        "prismatic_residual_mm": _mm(fit.residuals.get("prismatic", np.nan)),
        "noise_mm": _mm(fit.noise),
        "limit_mm": _mm(fit.limit),
        "rotation_dof": fit.rot_dof,
        "translation_dof": fit.trans_dof,
        "translation_dof_about_pivot": fit.pivot_trans_dof,
    }


def unexplained(unconnected: list[int], fits: dict[tuple[int, int], JointFit]) -> list[Diagnostic]:
    """A ``no_single_joint`` diagnostic for each of the ``unconnected`` bodies, from the chain's ``fits``
    (parent, child) -> fit: the fit that leaves the least of the body's motion unexplained."""
    out = []
    for b in unconnected:
        tried = [f for (_, child), f in fits.items() if child == b and np.isfinite(f.residual)]
        if not tried:
            out.append(Diagnostic("no_single_joint", (b,), "body {0} is seen in too few frames with any chain body"))
            continue
        best = min(tried, key=lambda f: f.cost)
        model = "revolute" if best.residuals["revolute"] <= best.residuals["prismatic"] else "prismatic"
        pivot = (
            " about a fixed point (a universal or ball joint)" if best.rot_dof > 1 and not best.pivot_trans_dof else ""
        )
        out.append(
            Diagnostic(
                "no_single_joint",
                (b, best.parent),
                f"body {{0}} moves against body {{1}} with {best.rot_dof} rotational{pivot} and "
                f"{best.pivot_trans_dof} translational degrees of freedom; no single joint fits: the best, {model}, "
                f"leaves {_shown(_mm(best.residuals[model]))} mm of {_shown(_mm(best.residuals['rigid']))} mm "
                f"(noise {_shown(_mm(best.noise))} mm): two links moving as one body, or a link not found between them",
                _evidence(best),
            )
        )
    return out


def _weak(fit: JointFit) -> bool:
    """The child's motion (the rigid model's residual) is below ``WEAK`` times the joint's rigid limit."""
    return fit.residuals.get("rigid", np.inf) < WEAK * fit.limit


def unsure_leaves(
    joints: list[JointFit], counts: np.ndarray, small: int, fits: Mapping[tuple[int, int], JointFit]
) -> list[int]:
    """The children of chain ``joints`` with fewer than ``small`` keypoints (``counts`` by body), no child of
    their own and a joint that is unsure: weakly excited (unless turned far, :func:`_turned`; ``fits``: the
    chain's fits, (parent, child) -> fit), or leaving more than the noise allows (taken only for explaining most
    of the motion). Learning drops them. The demo's UR5, seed 2, had 12 points of the shoulder
    and upper arm hung on the upper arm by a joint that moved them 7 mm RMS; with the queries of issue 19, its
    seed 2 had 15 points of three links hung on the world by a joint leaving 5.8 mm against a 3.3 mm limit. A
    revolute joint on the axis of its parent's own revolute joint is unsure too: its child's points lie about that
    joint, some of the links on both sides (the UR5, seed 10: 3 of the shoulder and 7 of the upper arm hung on the
    upper arm about the shoulder-lift axis, 2.8 deg and 5 mm from it)."""
    parents = {j.parent for j in joints}
    above = {j.child: j for j in joints}
    unsure = [
        j
        for j in joints
        if (_weak(j) and not _turned(j, fits)) or j.residual > j.limit or _coaxial(j, above.get(j.parent))
    ]
    return [j.child for j in unsure if j.child not in parents and counts[j.child] < small]


def _turned(fit: JointFit, fits: Mapping[tuple[int, int], JointFit]) -> bool:
    """A revolute joint turning its child by at least ``TURNED`` radians RMS (from the reference frame), the child
    moving against every other body it was fitted to by at least ``APART`` times its motion against its parent
    (no part of another body). The zoo's gantry, seed 2: its tool, a 2.4 cm bar tracked 2.9 mm off in motion,
    turned by 0.28 rad RMS, moved 6.2 mm RMS on its joint against a 3.8 mm rigid limit, 2 times as much against
    the trolley; a weak end body of the zoo's UR5 (seed 1, 5 points of the shoulder and 6 of the upper arm),
    turned by 0.24 rad, moved 1.15 times as much against another body as against its parent."""
    values = fit.values[np.isfinite(fit.values)]
    if fit.type != "revolute" or not len(values) or np.sqrt(np.mean(values**2)) < TURNED:
        return False
    motion = fit.residuals.get("rigid", np.inf)
    others = [f.residuals.get("rigid", np.inf) for (p, c), f in fits.items() if c == fit.child and p != fit.parent]
    return all(o >= APART * motion for o in others)


def _coaxial(fit: JointFit, parent: JointFit | None) -> bool:
    """Both revolute, about one line: within ``COAXIAL_RAD`` and ``COAXIAL_M``."""
    if parent is None or fit.type != "revolute" or parent.type != "revolute":
        return False
    a, b = fit.axis / np.linalg.norm(fit.axis), parent.axis / np.linalg.norm(parent.axis)
    d = np.asarray(fit.point) - np.asarray(parent.point)
    off = float(np.linalg.norm(d - np.dot(d, b) * b))
    return bool(np.arccos(min(abs(float(np.dot(a, b))), 1.0)) < COAXIAL_RAD and off < COAXIAL_M)


def stray(unconnected: list[int], counts: np.ndarray, small: int) -> list[int]:
    """The ``unconnected`` bodies with fewer than ``small`` keypoints (``counts`` by body): no single joint joins
    them to the chain. Learning drops them: on the zoo's klt tracks such bodies were a few points of two or three
    links that clustered together (the SCARA's seed 1: 7 of the quill, 3 of the outer arm)."""
    return [b for b in unconnected if counts[b] < small]


def weakly_excited(joints: list[JointFit]) -> list[Diagnostic]:
    """A ``weakly_excited`` diagnostic for each chain joint whose child's motion is weak (:func:`_weak`)."""
    out = []
    for fit in joints:
        motion, limit = fit.residuals.get("rigid", np.inf), fit.limit
        if _weak(fit):
            out.append(
                Diagnostic(
                    "weakly_excited",
                    (fit.child, fit.parent),
                    f"the {fit.type} joint of body {{0}} on body {{1}} moves it by "
                    f"{_shown(_mm(motion))} mm (RMS), less than {WEAK:g} times the {_shown(_mm(limit))} mm that "
                    "tells motion from noise: excite it more for a surer axis",
                    _evidence(fit),
                )
            )
    return out


def merged(body: int, fit: JointFit, sizes: tuple[int, int]) -> Diagnostic:
    """A ``merged`` diagnostic: two moving clusters of ``sizes`` keypoints joined as ``body``, ``fit`` their
    relative motion (within its rigid limit)."""
    limit = fit.limit
    return Diagnostic(
        "merged",
        (body,),
        f"two moving clusters ({sizes[0]} and {sizes[1]} keypoints) were joined as body {{0}}: they moved "
        f"{_shown(_mm(fit.residuals.get('rigid', np.nan)))} mm (RMS) against each other, within the "
        f"{_shown(_mm(limit))} mm rigid limit",
        _evidence(fit),
    )


def dropped(keypoints: int, why: str) -> Diagnostic:
    """A ``dropped`` diagnostic: ``keypoints`` tracks of a cluster or body left out of the model, and why."""
    return Diagnostic("dropped", (), f"{keypoints} keypoints left out: {why}", {"keypoints": keypoints})


def world_base(moving: int) -> Diagnostic:
    """A ``world_base`` diagnostic: none of ``moving`` posed clusters stands still."""
    return Diagnostic(
        "world_base",
        (),
        f"no cluster of the still scene was found (none of the {moving} posed clusters stands still): the chain "
        "hangs from the world of the calibrated cameras, a base with no keypoints of its own beyond those "
        "reassignment finds still, so estimates may not check that the cameras stayed put; texture part of the "
        "still scene in view (the floor, a stand)",
        {"moving_bodies": moving},
    )
