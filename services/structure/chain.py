"""The kinematic chain: stationary bodies first (no motion relative to the world), then, as a spanning tree grown
from them (Prim), the body joined to the tree by the best 1-DoF joint, and so on. A serial arm comes out as a
path; a branching mechanism as a tree. Joints are listed in the order the bodies were added.

The best joint: of the fits whose residual is within ``EQUALLY_GOOD`` times that of the lowest-cost fit, the one
whose child moves least relative to its parent. Motions compose along a chain, so where two attachments fit
equally well (two fingers on parallel slides: each finger slides relative to the other as well as relative to
the palm; two parallel slides in series) the one with the least motion is the real joint, the other the sum of
two joints' motions."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from services.structure.joints import JointFit

EQUALLY_GOOD = 2.0


@dataclass(frozen=True)
class Chain:
    order: list[int]  # body ids, base first
    joints: list[JointFit]  # in chain order; joints[i].child == order[i + 1]
    unconnected: list[int]  # bodies no 1-DoF joint reaches
    fits: dict[tuple[int, int], JointFit] = field(default_factory=dict)  # every fit the joints were chosen from


def build_chain(base: int, bodies: list[int], fit_pair: Callable[[int, int], JointFit]) -> Chain:
    """``fit_pair(l, m)``: the joint fit of body m relative to body l; called once for each pair (tree body,
    body outside it) that the growing tree meets, which is one direction of each pair at most."""
    order = [base]
    joints: list[JointFit] = []
    remaining = set(bodies) - {base}
    fits: dict[tuple[int, int], JointFit] = {}
    while remaining:
        candidates = []
        for parent in order:
            for child in sorted(remaining):
                if (parent, child) not in fits:
                    fits[parent, child] = fit_pair(parent, child)
                if fits[parent, child].type in ("revolute", "prismatic"):
                    candidates.append(fits[parent, child])
        if not candidates:
            break
        cheapest = min(candidates, key=lambda f: f.cost)
        best = min((f for f in candidates if f.residual <= EQUALLY_GOOD * cheapest.residual), key=motion)
        order.append(best.child)
        joints.append(best)
        remaining.discard(best.child)
    return Chain(order, joints, sorted(remaining), fits)


def motion(fit: JointFit) -> float:
    """How far (metres, the rigid model's residual) the fit's child moves relative to its parent."""
    return fit.residuals.get("rigid", np.inf)


def union_rigid(n: int, rigid_pairs: Sequence[tuple[int, int]], apart: Sequence[tuple[int, int]] = ()) -> np.ndarray:
    """Group labels (n,) that join bodies connected by rigid pairs (union-find), in the order given (the surest
    first), except where a union would put a pair of ``apart`` (bodies measured moving against each other) in
    one group: a small cluster near a joint's axis fits rigid against the bodies on both sides of the joint,
    and would otherwise join them."""
    parent = list(range(n))
    against: list[set[int]] = [set() for _ in range(n)]  # per root: the roots its group must stay apart from
    for a, b in apart:
        against[a].add(b)
        against[b].add(a)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in rigid_pairs:
        ra, rb = find(a), find(b)
        if ra == rb or rb in against[ra]:
            continue
        keep, gone = min(ra, rb), max(ra, rb)
        parent[gone] = keep
        against[keep] |= against[gone]
        for r in against[gone]:
            against[r].discard(gone)
            against[r].add(keep)
        against[gone] = set()
    roots = [find(i) for i in range(n)]
    uniq = {r: k for k, r in enumerate(dict.fromkeys(roots))}
    return np.array([uniq[r] for r in roots])
