"""When the live follower estimates a frame set from the model's reference frame alone (a cold start, "anchored")
instead of following it from the last one: the following drifts while the mechanism moves far (the UR5's wrist
joints 2-9 deg after 30 deg of the joints before them, at 640x480), and a body whose keypoints it lost one by one
stays lost (its joint null) until a search from the reference finds it again. A cold start costs several followed
estimates, so it is done once the mechanism stands still (no body's followed keypoints moved over ``STILL_PX``
between frame sets, ``STILL_SETS`` in a row) after moving (a body's keypoints moved over ``MOVED_PX`` since the last
anchored frame set), and, while it stands still, again every ``RETRY_S`` while a joint has been null for
``NULL_SETS`` frame sets. Not while it moves: over the UR5's multisine (``bench.live``), anchoring on nulls while
moving took the nulls from 20 to 16% but the error p95 (all joints) from 1.8 to 31 deg: a wrong value is worse than
a null, which says the joint is not seen. Pure: no bus, times given.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from services.tracker.relocate import Sighting

STILL_PX = 0.1  # a body's median keypoint motion between two frame sets under which it stands still
MOVED_PX = 0.15  # ... and since the last anchored frame set over which it has moved
MIN_POINTS = 3  # a body's keypoints seen in both sightings that tell its motion
STILL_SETS = 2
NULL_SETS = 3
RETRY_S = 5.0


def motion_px(
    before: Mapping[str, Sighting], after: Mapping[str, Sighting], bodies: Mapping[str, np.ndarray]
) -> float | None:
    """The largest image motion (pixels) of a body between two sightings: per camera and body (``bodies``: per
    camera, the body of each of its keypoints), the median over the body's keypoints both saw (``MIN_POINTS`` or
    more); None where no body was seen twice (the motion cannot be told)."""
    medians = []
    for cid, now in after.items():
        then = before.get(cid)
        if then is None or then.uv.shape != now.uv.shape or cid not in bodies:
            continue
        both = then.visible & now.visible
        shift = np.linalg.norm(now.uv - then.uv, axis=1)
        for b in np.unique(bodies[cid][both]):
            on = both & (bodies[cid] == b)
            if on.sum() >= MIN_POINTS:
                medians.append(float(np.median(shift[on])))
    return max(medians) if medians else None


@dataclass(frozen=True)
class Anchoring:
    """What the follower has seen of the stream: frame sets in a row that stood still, whether the mechanism
    moved since the last anchored one (its sightings, and when it was), frame sets in a row with a joint null."""

    still: int = 0
    moved: bool = True
    anchor: Mapping[str, Sighting] = field(default_factory=dict)
    anchored_at: float = -np.inf
    nulls: int = 0

    def due(self, now: float) -> bool:
        """Whether the next frame set is to be estimated from the reference frame alone."""
        if self.still < STILL_SETS:
            return False
        return self.moved or (self.nulls >= NULL_SETS and now - self.anchored_at >= RETRY_S)

    def after(
        self,
        anchored: bool,
        last: Mapping[str, Sighting],
        sightings: Mapping[str, Sighting],
        bodies: Mapping[str, np.ndarray],
        positions: np.ndarray,
        now: float,
    ) -> Anchoring:
        """The state after an estimate (``anchored`` or followed from the ``last`` sightings) that saw the keypoints
        at ``sightings`` and gave joint values ``positions`` (NaN: null)."""
        nulls = self.nulls + 1 if not np.isfinite(positions).all() else 0
        if anchored:
            return Anchoring(still=0, moved=False, anchor=dict(sightings), anchored_at=now, nulls=nulls)
        step = motion_px(last, sightings, bodies)
        still = self.still + 1 if step is not None and step <= STILL_PX else 0
        since = motion_px(self.anchor, sightings, bodies)
        moved = self.moved or since is None or since > MOVED_PX
        return replace(self, still=still, moved=moved, nulls=nulls)
