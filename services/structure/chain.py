"""The kinematic chain: stationary bodies first (no motion relative to the world), then, as a minimum spanning
tree over joint costs grown from them (Prim), the body joined to the tree by the best-fitting 1-DoF joint, and
so on. A serial arm comes out as a path; a branching mechanism as a tree. Joints are listed in the order the
bodies were added."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from services.structure.joints import JointFit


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
        best: JointFit | None = None
        for parent in order:
            for child in sorted(remaining):
                if (parent, child) not in fits:
                    fits[parent, child] = fit_pair(parent, child)
                fit = fits[parent, child]
                if fit.type not in ("revolute", "prismatic"):
                    continue
                if best is None or fit.cost < best.cost:
                    best = fit
        if best is None:
            break
        order.append(best.child)
        joints.append(best)
        remaining.discard(best.child)
    return Chain(order, joints, sorted(remaining), fits)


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
