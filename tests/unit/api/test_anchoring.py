"""When the live follower estimates a frame set from the reference frame alone: once every body's keypoints stand
still after a motion since the last anchored frame set, and while a joint stays null (at most every RETRY_S)."""

import numpy as np

from services.api.anchoring import MOVED_PX, NULL_SETS, RETRY_S, STILL_PX, STILL_SETS, Anchoring, motion_px
from services.tracker.relocate import Sighting

BODIES = {"c0": np.array([0, 0, 0, 1, 1, 1, 1])}  # the base's 3 keypoints, then a moving body's 4


def _seen(uv, visible=None) -> Sighting:
    uv = np.asarray(uv, np.float32)
    n = len(uv)
    vis = np.ones(n, bool) if visible is None else np.asarray(visible)
    return Sighting(np.zeros((4, 4), np.uint8), uv, vis, np.zeros(n, int), 0, np.zeros((n, 3, 3), np.float32))


def _arm(shift: float) -> dict[str, Sighting]:
    """The base still, the moving body's keypoints ``shift`` pixels to the right of where they started."""
    uv = np.array([[10, 10], [20, 10], [30, 10], [50, 50], [60, 50], [70, 50], [80, 50]], float)
    uv[3:, 0] += shift
    return {"c0": _seen(uv)}


def test_motion_is_the_largest_bodys_median_over_its_keypoints_seen_in_both():
    assert motion_px(_arm(0.0), _arm(2.0), BODIES) == 2.0  # the base stands: a camera's median would say 0
    hidden = _seen(_arm(2.0)["c0"].uv, [True, True, True, False, False, True, True])  # 2 of the body's left
    assert motion_px(_arm(0.0), {"c0": hidden}, BODIES) == 0.0
    assert motion_px({}, _arm(1.0), BODIES) is None
    assert motion_px(_arm(0.0), {"c0": _seen(_arm(0.0)["c0"].uv, [False] * 7)}, BODIES) is None


def _stream(shifts: list[float]) -> list[int]:
    """The frame sets anchored when the moving body stands at ``shifts`` (pixels) one frame set after another."""
    s, q, out, last = Anchoring(), np.zeros(2), [], _arm(shifts[0])
    for k, x in enumerate(shifts):
        due = k == 0 or s.due(float(k))  # the follower's first frame set is anchored: nothing to follow
        if due:
            out.append(k)
        s = s.after(due, last, _arm(x), BODIES, q, float(k))
        last = _arm(x)
    return out


def test_anchors_once_the_mechanism_stands_still_after_moving_since_the_last_anchor():
    moving = [0.0, 5.0, 10.0]
    standing = [10.0] * 6
    assert _stream([0.0] * 5) == [0]  # the first frame set (nothing anchored yet), then never while it stands
    assert _stream(moving + standing) == [0, 2 + 1 + STILL_SETS]
    # a creep under STILL_PX per frame set, over MOVED_PX in all: anchored again once it stands still
    creep = [10.0 + 0.5 * STILL_PX * k for k in range(1, 2 * int(MOVED_PX / STILL_PX) + 4)]
    assert _stream(moving + standing + creep + [creep[-1]] * 4)[:2] == [0, 2 + 1 + STILL_SETS]
    assert len(_stream(moving + standing + creep + [creep[-1]] * 4)) == 3
    small = [10.0 + 0.5 * MOVED_PX] * 6  # a small correction: followed from the anchor, not anchored again
    assert _stream(moving + standing + small) == [0, 2 + 1 + STILL_SETS]


def test_a_joint_null_while_standing_still_anchors_at_most_every_retry_s_and_never_while_moving():
    s, nan = Anchoring(), np.array([0.0, np.nan])
    times, anchored = np.arange(0.0, 4 * RETRY_S, 0.5), []
    for k, t in enumerate(times):
        due = k == 0 or s.due(float(t))  # the follower's first frame set is anchored: nothing to follow
        anchored.append(due)
        x = 5.0 * min(k, 10)  # moving for 10 frame sets, then standing still
        s = s.after(due, _arm(5.0 * max(k - 1, 0) if k <= 10 else 50.0), _arm(x), BODIES, nan, float(t))
    at = times[anchored]
    assert at[0] == 0.0 and (at[1:] > 5.0).all(), at  # none while it moved
    assert (np.diff(at[1:]) >= RETRY_S).all() and len(at) >= 3, at  # standing: the first, then every RETRY_S
    assert 0.5 * NULL_SETS <= RETRY_S
    assert not s.after(False, _arm(50.0), _arm(50.0), BODIES, np.zeros(2), 100.0).due(100.0)  # seen again
