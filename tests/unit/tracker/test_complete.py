"""Depth-aided completion on a ray-cast scene with known answers: a textured board turning in front of a textured
wall, a plate passing in front of the board, and tracks that a 2D tracker lost while their points were in view."""

from dataclasses import dataclass, replace

import cv2
import numpy as np
import pytest

from services.tracker.complete import CompletionConfig, complete, partners
from services.tracker.interface import Tracks2D
from shared.geometry import project

W, H = 192, 160
K = np.array([[300.0, 0.0, 96.0], [0.0, 300.0, 80.0], [0.0, 0.0, 1.0]])
FRAMES = 40
BOARD = 0.3  # m, half the board's side
CENTRE = np.array([0.0, 0.0, 1.2])
WALL_Z = 2.0
PLATE_Z, PLATE_FRAMES = 0.8, range(18, 26)  # the plate covers the board's left half in these frames
LOST = range(12, 32)  # frames the lost tracks are missing in


def texture(rng, size, blob):
    img = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), blob)
    return (img - img.min()) / (img.max() - img.min()) * 255


def turn(k):
    """The board's rotation in frame k: about the vertical image axis, up to 0.5 rad."""
    a = 0.5 * np.sin(np.pi * k / FRAMES)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def centre(k):
    """The board's centre in frame k: it moves 10 cm to the right and back as it turns (no point of it is still)."""
    return CENTRE + [0.1 * np.sin(np.pi * k / FRAMES), 0.0, 0.0]


def plate(k):
    """(H, W) where the plate covers the image in frame k."""
    covered = np.zeros((H, W), bool)
    if k in PLATE_FRAMES:
        covered[20:140, 20:92] = True
    return covered


def render(rng):
    """RGB (T, H, W, 3), depth (T, H, W) metres with 2 mm noise."""
    board, wall = texture(rng, 256, 3.0), texture(rng, 256, 3.0)
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    wall_xy = rays[..., :2] * WALL_Z
    wall_img = cv2.remap(wall, *(((wall_xy + 1.0) / 2.0 * 255).astype(np.float32).transpose(2, 0, 1)), cv2.INTER_LINEAR)
    rgb, depth = [], []
    for k in range(FRAMES):
        R = turn(k)
        n = R[:, 2]
        lam = (n @ centre(k)) / (rays @ n)
        body = (rays * lam[..., None] - centre(k)) @ R  # R^T (X - c), row-wise
        on = (np.abs(body[..., 0]) <= BOARD) & (np.abs(body[..., 1]) <= BOARD) & (lam > 0)
        tex = ((body[..., :2] + BOARD) / (2 * BOARD) * 255).astype(np.float32)
        img = np.where(on, cv2.remap(board, tex[..., 0], tex[..., 1], cv2.INTER_LINEAR), wall_img)
        z = np.where(on, lam, WALL_Z)
        covered = plate(k)
        img[covered], z[covered] = 128.0, PLATE_Z
        rgb.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
        depth.append((z + rng.normal(0.0, 0.002, z.shape)).astype(np.float32))
    return np.stack(rgb), np.stack(depth)


def truth():
    """Ground-truth tracks (T, N, 2), visibility (T, N), which tracks are on the board (N,) and which of those
    are at its left edge (N,), 4 mm in, about a pixel: a grid on the board, a column at its edge and a grid on
    the wall around it."""
    s = np.linspace(-0.8, 0.8, 9) * BOARD
    edge = np.linspace(-0.6, 0.6, 7) * BOARD
    board = np.array([[x, y, 0.0] for x in s for y in s] + [[0.004 - BOARD, y, 0.0] for y in edge])
    uv = np.stack([project(K, centre(k) + board @ turn(k).T)[0] for k in range(FRAMES)])
    wall_uv = np.array([[x, y] for x in (8.0, 184.0) for y in np.linspace(8, 152, 10)])
    uv = np.concatenate([uv, np.broadcast_to(wall_uv, (FRAMES, *wall_uv.shape))], axis=1).astype(np.float32)
    visible = np.ones(uv.shape[:2], bool)
    for k in range(FRAMES):
        px = np.clip(np.rint(uv[k]).astype(int), 0, [W - 1, H - 1])
        visible[k] = ~plate(k)[px[:, 1], px[:, 0]]
    n = np.arange(uv.shape[1])
    return uv, visible, n < len(board), (n >= len(board) - len(edge)) & (n < len(board))


@dataclass(frozen=True)
class Scene:
    rgb: np.ndarray
    depth: np.ndarray
    uv: np.ndarray  # the truth
    visible: np.ndarray
    on_board: np.ndarray
    at_edge: np.ndarray
    lost: np.ndarray  # (T, N) the observations the tracker missed although they are visible
    tracked: Tracks2D  # what the tracker returned


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    rgb, depth = render(rng)
    uv, visible, on_board, at_edge = truth()
    lost = np.zeros(visible.shape, bool)
    lost[LOST.start : LOST.stop, on_board & ~at_edge & (np.arange(len(on_board)) % 3 == 0)] = True  # every third
    tracked = Tracks2D(np.where(lost[..., None], np.nan, uv), visible & ~lost, np.zeros((uv.shape[1], 32), np.uint8))
    return Scene(rgb, depth, uv, visible, on_board, at_edge, lost, tracked)


def test_points_lost_in_view_are_completed_where_they_are(scene):
    out = complete(scene.tracked, scene.rgb, scene.depth, K)
    back = scene.lost & scene.visible
    assert out.visible[back].mean() > 0.95
    err = np.linalg.norm(out.uv[back & out.visible] - scene.uv[back & out.visible], axis=1)
    assert np.median(err) < 0.1 and np.percentile(err, 95) < 0.5  # aligned on the reference patch ...
    assert err.max() < 2.0  # ... or, where the alignment fails, predicted by the partners
    assert np.array_equal(out.visible[~scene.lost], scene.tracked.visible[~scene.lost])  # the rest stays as it was


def test_points_covered_by_something_nearer_stay_hidden(scene):
    out = complete(scene.tracked, scene.rgb, scene.depth, K)
    assert (scene.lost & ~scene.visible).sum() > 20  # the plate does cover lost tracks
    assert not out.visible[~scene.visible].any()


def test_a_point_at_an_edge_where_the_sensor_dropped_most_depth_pixels_is_completed(scene):
    # as a structured-light sensor does: within 2 px of a depth edge, two pixels in three have no depth, in the
    # frames the tracks are lost in (the queries are chosen off depth edges: lift.query_mask)
    depth = scene.depth.copy()
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    box = np.ones((5, 5), np.uint8)
    for f in depth[LOST.start : LOST.stop]:
        f[(cv2.dilate(f, box) - cv2.erode(f, box) > 0.03) & ((u + v) % 3 != 0)] = 0.0
    lost = np.zeros(scene.visible.shape, bool)
    lost[LOST.start : LOST.stop, scene.at_edge] = True
    tracked = replace(scene.tracked, visible=scene.tracked.visible & ~lost)
    out = complete(tracked, scene.rgb, depth, K)
    back = lost & scene.visible
    assert back.sum() > 50
    assert out.visible[back].mean() > 0.9
    assert not out.visible[lost & ~scene.visible].any()  # the plate covers some


def test_points_whose_rigid_partners_are_hidden_too_are_not_placed_by_points_that_move_otherwise(scene):
    # the board's other tracks seen in the reference frame alone: the lost ones have no partner seen while they
    # are lost, and the wall's tracks, seen all along, do not move with the board
    vis = scene.tracked.visible.copy()
    vis[1:, ~scene.lost.any(0) & scene.on_board] = False
    out = complete(replace(scene.tracked, visible=vis), scene.rgb, scene.depth, K)
    assert not out.visible[scene.lost].any()


def test_rigid_partners_are_the_tracks_that_keep_their_distance():
    rng = np.random.default_rng(3)
    still = rng.uniform(-0.2, 0.2, (30, 3)) + [0.0, 0.0, 1.5]
    arm = rng.uniform(-0.2, 0.2, (30, 3))  # among the still points; it turns as the board does and moves 30 cm
    X = np.stack(
        [np.concatenate([still, arm @ turn(k).T + [0.3 * np.sin(np.pi * k / FRAMES), 0.0, 1.4]]) for k in range(FRAMES)]
    )
    X = (X + rng.normal(0.0, 0.001, X.shape)).astype(np.float32)
    seen = rng.random(X.shape[:2]) < 0.9
    seen[0] = True
    cand, partner, _ = partners(X, seen, 0, CompletionConfig(candidates=40))
    body = np.arange(60) >= 30
    same = body[cand] == body[:, None]
    # a distance may stay nearly constant by chance (a point moving about on a sphere around another): rare, and
    # the trimmed fit drops such a partner where it does not move with the rest
    assert partner[~same].mean() < 0.01
    assert partner[same].mean() > 0.95


def test_an_observation_dragged_off_its_point_is_dropped_and_placed_again_where_the_point_is(scene):
    # three board tracks slide 15 px down the board in frames 4-11 (as a patch on a texture without corners
    # slides when an occluder's edge passes over it); their depth stays the board's, so only their partners tell
    dragged = np.array([4 * 9 + 1, 4 * 9 + 4, 4 * 9 + 7])  # the middle column of the board's grid, not lost
    assert scene.on_board[dragged].all() and not scene.lost[:, dragged].any()
    frames = np.arange(4, 12)
    uv = scene.tracked.uv.copy()
    uv[frames[:, None], dragged] += np.float32([0.0, 15.0])
    out = complete(replace(scene.tracked, uv=uv), scene.rgb, scene.depth, K)
    assert out.visible[frames[:, None], dragged].all()
    err = np.linalg.norm(out.uv[frames[:, None], dragged] - scene.uv[frames[:, None], dragged], axis=-1)
    assert err.max() < 1.0
    kept = np.ones(scene.visible.shape, bool)
    kept[frames[:, None], dragged] = False
    assert np.array_equal(out.visible[kept & ~scene.lost], scene.tracked.visible[kept & ~scene.lost])
