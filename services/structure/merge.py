"""Bodies merged once posed: the stationary ones into one base, and moving clusters that turn out rigidly joined
(the best fits first), but never two large clusters that turn against each other (a small cluster near a
joint's axis fits rigid against both sides of the joint)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from services.structure import diagnostics as dg
from services.structure.chain import union_rigid
from services.structure.joints import Body, analyse_pair, turn
from services.structure.segment import pose_body
from shared.tracks import Tracks3D


class Limits(Protocol):
    """What merging reads of the learner's settings (:class:`services.structure.learn.LearnConfig`)."""

    @property
    def fit_tolerance(self) -> float: ...
    @property
    def apart_min_tracks(self) -> int: ...
    @property
    def apart_min_turn(self) -> float: ...
    @property
    def reference_frame(self) -> int: ...


def merge_rigid(
    tracks: Tracks3D,
    bodies: list[Body],
    members: list[np.ndarray],
    stationary: list[bool],
    config: Limits,
    level: float,
) -> tuple[list[Body], list[np.ndarray], list[bool], list[dg.Diagnostic]]:
    """The bodies, their members and which are stationary after merging (module docstring); merged groups are
    posed again from all their members (``level``: the keypoints' per-axis noise, metres); what was merged or
    could not be posed, said."""
    ref = config.reference_frame
    notes: list[dg.Diagnostic] = []
    pairs = [
        (a, b) for a in range(len(bodies)) for b in range(len(bodies)) if a < b and stationary[a] and stationary[b]
    ]
    rigid, apart, fits = [], [], {}
    for a in range(len(bodies)):
        for b in range(a + 1, len(bodies)):
            if stationary[a] or stationary[b]:
                continue
            fit = analyse_pair(a, b, bodies[a], bodies[b], tracks.frames, config.fit_tolerance)
            if fit.type == "rigid":
                rigid.append((fit.residual / max(fit.noise, 1e-9), a, b))
                fits[a, b] = fit
            elif (
                min(len(members[a]), len(members[b])) >= config.apart_min_tracks
                and turn(bodies[a], bodies[b]) >= config.apart_min_turn
            ):
                apart.append((a, b))
    pairs += [(a, b) for _, a, b in sorted(rigid)]
    group = union_rigid(len(bodies), pairs, apart)
    if group.max() + 1 < len(bodies):  # pose again only the groups that merged
        merged_bodies: list[Body] = []
        merged_members: list[np.ndarray] = []
        merged_stationary: list[bool] = []
        for g in range(group.max() + 1):
            parts = np.flatnonzero(group == g)
            if len(parts) == 1:
                got: tuple[Body, np.ndarray] | None = (bodies[parts[0]], members[parts[0]])
            else:
                got = pose_body(tracks, np.sort(np.concatenate([members[b] for b in parts])), ref, level)
            if got is None:
                notes.append(dg.dropped(sum(len(members[b]) for b in parts), "merged clusters not posed together"))
            else:
                notes += [
                    dg.merged(len(merged_bodies), f, (len(members[a]), len(members[b])))
                    for (a, b), f in fits.items()
                    if group[a] == group[b] == g
                ]
                merged_bodies.append(got[0])
                merged_members.append(got[1])
                merged_stationary.append(any(stationary[b] for b in parts))
        bodies, members, stationary = merged_bodies, merged_members, merged_stationary
    return bodies, members, stationary, notes
