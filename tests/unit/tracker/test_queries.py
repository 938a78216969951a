"""Query selection: a faintly textured moving link beside a floor of many strong corners still gets its share."""

import cv2
import numpy as np

from services.tracker.lift import LiftConfig, query_mask
from services.tracker.queries import MIN_DISTANCE, MOTION_SHARE, motion_mask, select_queries

H, W = 480, 640
LINK = (slice(200, 260), slice(300, 380))  # rows, columns of the link in the reference frame


def _frames(rng):
    floor = rng.integers(0, 256, (H, W)).astype(np.float32)  # tens of thousands of strong corners
    faint = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 1.5)
    faint = 120 + 12 * (faint - faint.mean()) / faint.std()  # a low-contrast texture
    frames = []
    for shift in (0, 4, 8):  # the link slides right
        img = floor.copy()
        rows, cols = LINK
        img[rows, cols.start + shift : cols.stop + shift] = faint[rows, cols]
        frames.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
    return np.stack(frames)


def test_a_faint_moving_link_gets_queries_beside_a_floor_of_strong_corners():
    frames = _frames(np.random.default_rng(0))
    q, desc = select_queries(frames, 300)
    rows, cols = LINK
    on_link = (q[:, 1] >= rows.start) & (q[:, 1] < rows.stop) & (q[:, 0] >= cols.start) & (q[:, 0] < cols.stop)
    assert on_link.sum() >= 50  # the moving budget, 60 % of 300, goes to the only moving region there is
    assert on_link.sum() <= round(MOTION_SHARE * 300) + 10
    assert len(q) == len(desc) and len(q) > 250


def test_still_corners_on_a_texture_of_streaks_are_left_out():
    # the left half textured in two directions, the right half in streaks along the rows (a rail's grain): a
    # patch there slides along them unseen, and the still scene has corners to spare elsewhere
    rng = np.random.default_rng(1)
    blob = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 1.0)
    streaks = cv2.GaussianBlur(rng.random((H, 1)).astype(np.float32), (0, 0), 1.0)
    grain = np.broadcast_to(streaks, (H, W)) + 0.2 * (blob - blob.mean())  # streaks, a little grainy
    img = np.where(np.arange(W)[None, :] < W // 2, blob, grain)
    img = ((img - img.min()) / (img.max() - img.min()) * 255).astype(np.uint8)
    frames = np.repeat(img[None, ..., None], 3, axis=3)
    q, _ = select_queries(frames[:1], 400)
    assert len(q) > 300
    # a few grainy spots among the streaks vary in two directions; the even spread takes them (7 measured)
    assert (q[:, 0] > W // 2 + 10).sum() <= 10


def _covering_frames(rng):
    """A floor of dots; from frame 2 a nearer plate (depth 1 m against the floor's 2 m) slides over its right half."""
    floor = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 1.5)
    floor = (255 * (floor - floor.min()) / np.ptp(floor)).astype(np.uint8)
    frames, depth = [], []
    for k in range(5):
        img, d = floor.copy(), np.full((H, W), 2.0, np.float32)
        if k >= 2:
            img[:, W // 2 :], d[:, W // 2 :] = 30, 1.0
        frames.append(np.repeat(img[..., None], 3, axis=2))
        depth.append(d)
    return np.stack(frames), np.stack(depth)


def test_a_surface_about_to_be_covered_is_not_moving_when_depth_tells():
    frames, depth = _covering_frames(np.random.default_rng(2))
    assert motion_mask(frames, 0)[:, W // 2 + 20 :].all()  # by its pixels alone, the floor there changes
    assert not motion_mask(frames, 0, depth=depth).any()  # but something nearer covers it: it does not move
    depth[3, :, W // 2 :] = np.nan  # nor where a frame's depth is unknown
    assert not motion_mask(frames, 0, depth=depth).any()


def test_a_thin_moving_bar_gets_queries():
    """A bar 9 px tall moving in front of a still floor of strong corners (a hook seen from afar): the query
    mask's thin margin and the moving region's own corners give it queries, each with an ORB descriptor."""
    rng = np.random.default_rng(3)
    floor = rng.integers(0, 256, (H, W)).astype(np.float32)
    bar = cv2.GaussianBlur(rng.standard_normal((9, 200)).astype(np.float32), (0, 0), 1.2)
    bar = 120 + 25 * bar / bar.std()
    frames, depth = [], []
    for shift in (0, 3, 6):
        img, d = floor.copy(), np.full((H, W), 2.0, np.float32)
        img[240:249, 200 + shift : 400 + shift], d[240:249, 200 + shift : 400 + shift] = bar, 1.0
        frames.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
        depth.append(d)
    frames = np.stack(frames)
    depth = np.stack(depth)
    q, desc = select_queries(frames, 300, mask=query_mask(depth[0], LiftConfig()), depth=depth)
    on_bar = (q[:, 1] >= 240) & (q[:, 1] < 249) & (q[:, 0] >= 200) & (q[:, 0] < 400)
    assert on_bar.sum() >= 5  # measured 7 (none before the thin margin and the moving corners)
    assert len(desc) == len(q) and desc[on_bar].any(1).all()  # every one has an ORB descriptor


def test_the_still_scenes_unused_share_goes_to_the_moving_regions():
    """A textured link sliding over a blank wall: the still scene has no corners for its 40%, so the link's
    corners get the whole budget, and no two queries lie nearer than the minimum distance."""
    rng = np.random.default_rng(4)
    link = rng.integers(0, 256, (120, 160)).astype(np.uint8)
    frames = np.full((3, H, W, 3), 90, np.uint8)
    for k, shift in enumerate((0, 4, 8)):
        frames[k, 180:300, 240 + shift : 400 + shift] = link[..., None]
    q, _ = select_queries(frames, 300)
    assert len(q) == 300
    near_link = (q[:, 1] >= 176) & (q[:, 1] < 304) & (q[:, 0] >= 236) & (q[:, 0] < 412)  # its corners, and its edge's
    assert near_link.all()
    d = np.linalg.norm(q[:, None] - q[None], axis=-1) + 1e9 * np.eye(len(q))
    assert d.min() >= MIN_DISTANCE
