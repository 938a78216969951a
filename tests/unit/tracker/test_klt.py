"""The klt backend on small synthetic sequences with known answers."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from services.tracker import align
from services.tracker.interface import TrackerError
from services.tracker.klt import KltConfig, KltTracker
from services.tracker.queries import select_queries
from services.tracker.search import LostSearch, neighbour_graph, predict


def texture(rng, h, w, blob=3.0):
    """Random blobs, smooth enough for sub-pixel tracking."""
    img = rng.random((h, w)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), blob)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def moving_patch(rng, frames=20, shift=(1.3, 0.7), size=(160, 200)):
    """A textured patch translating over a textured static background by ``shift`` px per frame: the exact
    motion of every point on it is known."""
    h, w = size
    bg = texture(rng, h, w, 2.0)
    patch = texture(rng, 60, 60, 2.0)
    out = []
    for k in range(frames):
        img = bg.copy().astype(np.float32)
        x0, y0 = 40 + shift[0] * k, 40 + shift[1] * k
        M = np.float32([[1, 0, x0], [0, 1, y0]])
        warped = cv2.warpAffine(patch.astype(np.float32), M, (w, h), flags=cv2.INTER_LINEAR)
        mask = cv2.warpAffine(np.ones((60, 60), np.float32), M, (w, h), flags=cv2.INTER_LINEAR)
        img = img * (1 - mask) + warped * mask
        out.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2))
    return np.stack(out)


def swept(scene, occluder, frames, speed):
    """``frames`` images of ``scene`` (H, W) with ``occluder`` (80, w) sweeping left to right over rows 40-120,
    ``speed`` px a frame from just off the left edge, and the occluder's left edge in each (T,)."""
    width = occluder.shape[1]
    edges = -width + speed * np.arange(frames)
    out = []
    for x in edges:
        img = scene.copy()
        lo, hi = max(x, 0), min(x + width, scene.shape[1])
        if hi > lo:
            img[40:120, lo:hi] = occluder[:, lo - x : hi - x]
        out.append(np.repeat(img[..., None], 3, axis=2))
    return np.stack(out), edges


def test_moving_patch_is_tracked_within_half_a_pixel(rng):
    frames = moving_patch(rng)
    queries = np.array([[60.0, 60.0], [75.5, 62.25], [88.0, 85.0], [55.0, 90.0]], np.float32)  # inside the patch
    tracks = KltTracker().track(frames, queries)
    k = np.arange(len(frames))[:, None]
    truth = queries[None] + np.stack([1.3 * k, 0.7 * k], -1)
    assert tracks.visible.all()
    assert np.abs(tracks.uv - truth).max() < 0.5
    assert tracks.descriptors.shape == (4, 32)


def test_occluded_points_are_flagged_and_reidentified(rng):
    h, w, T = 160, 200, 30
    scene = texture(rng, h, w, 2.0)
    frames, x = swept(scene, texture(rng, 80, 40, 2.0), T, 10)  # an occluder sweeping across the image
    queries = np.array([[100.0, 80.0], [101.5, 70.0], [150.0, 60.0]], np.float32)
    tracks = KltTracker().track(frames, queries)
    for i, (u, _) in enumerate(queries):
        covered = (np.maximum(x, 0) - 6 <= u) & (u <= x + 40 + 6)
        strictly = (x + 3 <= u) & (u <= x + 37)
        assert not tracks.visible[strictly, i].any(), f"query {i} visible while hidden"
        after = np.flatnonzero(~covered & (np.arange(T) > np.flatnonzero(covered).max()))
        assert tracks.visible[after, i].mean() > 0.9, f"query {i} not re-identified"
        assert np.abs(tracks.uv[after][tracks.visible[after, i], i] - queries[i]).max() < 0.5


def test_queries_spread_over_the_image_and_respect_the_mask(rng):
    frames = moving_patch(rng, frames=3)
    mask = np.zeros(frames.shape[1:3], bool)
    mask[:, 100:] = True
    q, desc = select_queries(frames, 50, mask=mask)
    assert 20 <= len(q) <= 50 and desc.shape == (len(q), 32)
    assert (q[:, 0] >= 100 - 1).all()
    d = np.linalg.norm(q[:, None] - q[None], axis=2) + np.eye(len(q)) * 1e9
    assert d.min() >= 3.0  # grid suppression: no two queries on top of each other


@pytest.mark.parametrize(
    ("frames", "match"),
    [
        (np.zeros((0, 64, 64, 3), np.uint8), "empty sequence"),
        (np.zeros((3, 64, 64), np.uint8), "must be \\(T, H, W, 3\\)"),
        (np.zeros((3, 64, 64, 3), np.float32), "uint8"),
    ],
)
def test_bad_frames_are_refused(frames, match):
    with pytest.raises(TrackerError, match=match):
        KltTracker().track(frames, np.array([[10.0, 10.0]]))


def test_featureless_image_is_refused():
    flat = np.full((4, 64, 64, 3), 128, np.uint8)
    with pytest.raises(TrackerError, match="featureless"):
        select_queries(flat, 100)


def test_a_lost_track_moves_like_the_neighbours_that_moved_like_it():
    """A floor point next to a link that passes over it: its image neighbours on the link must not drag the
    prediction of where to search for it (on a repetitive texture the search would find a copy there)."""
    T = 4
    uv = np.zeros((T, 5, 2), np.float32)
    uv[:, 0] = [100, 100]  # the floor point, lost in frames 2 and 3
    for j, x in ((1, 110), (2, 90), (3, 100)):  # three neighbours on the moving link, 12 px a frame
        uv[:, j] = np.c_[x + 12 * np.arange(T), np.full(T, 95)]
    uv[:, 4] = [100, 110]  # one neighbour on the floor
    vis = np.ones((T, 5), bool)
    vis[2:, 0] = False
    neighbours = np.array([[1, 2, 3, 4]])
    pred = predict(np.array([3]), np.array([0]), np.array([1]), uv, vis, neighbours, 0)
    np.testing.assert_allclose(pred, [[100, 100]], atol=1e-4)


def test_a_track_that_no_longer_matches_the_reference_stays_while_it_looks_as_it_last_did(rng):
    """The reference check cuts a track whose patch no longer matches its reference patch, unless it still
    matches the patch it had when that check last passed (a link turning away changes its points' look
    gradually); a track that matches neither is cut, and one that passes keeps its latest look."""
    from services.tracker import align

    img = texture(rng, 120, 160, 1.5)
    pts = np.array([[40.0, 40.0], [80.0, 60.0], [120.0, 80.0], [60.0, 90.0], [100.0, 30.0]], np.float32)
    uv = np.stack([pts, pts])
    vis = np.ones((2, len(pts)), bool)
    tracker = KltTracker()
    reference = align.patches(img, pts, tracker.config.patch)
    seen = reference.copy()
    reference[:2] = 255 - seen[:2]  # tracks 0 and 1 no longer match theirs (the negative image) ...
    recent = 255 - seen
    recent[0] = seen[0]  # ... but track 0 looks as it did when it last matched
    neighbours = tracker.neighbour_graph(pts)
    tracker.verify(img, 1, np.arange(len(pts)), uv, vis, 0, reference, neighbours, recent)
    assert vis[1].tolist() == [True, False, True, True, True]
    np.testing.assert_allclose(recent[2:], align.patches(img, uv[1, 2:], tracker.config.patch), atol=1e-4)
    alone = vis.copy()
    alone[1] = True
    tracker.verify(img, 1, np.arange(len(pts)), uv, alone, 0, reference, neighbours)  # no second chance
    assert alone[1].tolist() == [False, False, True, True, True]


def test_an_occluded_point_on_a_repetitive_texture_is_not_found_on_a_copy_of_itself(rng):
    """Floor points under a link passing over them, on a texture that nearly repeats every 20 px (a tiled
    floor): they must not settle on the next copy of their patch, neither while the link comes near (with a
    pyramid level more, LK took a still point one tile over as the occluder entered the image) nor after it
    has passed (the structure stage took such tracks, all one tile off, for a body of their own)."""
    h, w, T, period = 160, 200, 24, 20
    tiles = np.tile(texture(rng, period, period, 1.5), (h // period, w // period))
    scene = (0.8 * tiles + 0.2 * texture(rng, h, w, 1.5)).astype(np.uint8)
    frames, x = swept(scene, texture(rng, 80, 30, 2.0), T, 8)
    queries = np.array([[100.0, 80.0], [105.0, 63.0]], np.float32)
    tracks = KltTracker().track(frames, queries)
    for i, (u, _) in enumerate(queries):
        covered = (x - 6 <= u) & (u <= x + 30 + 6)
        strictly = (x + 6 <= u) & (u <= x + 24)  # its whole patch
        assert not tracks.visible[strictly, i].any(), f"query {i} visible while hidden"
        seen = tracks.visible[:, i] & ~covered
        assert seen.sum() > 10
        assert np.abs(tracks.uv[seen, i] - queries[i]).max() < 0.5, f"query {i} found on a copy"


def turned_face(rng, bend=None):
    """Three views of a textured plane: the reference, a frame with the plane shifted a little (where a point at
    its centre was last seen), and the current frame with the plane turned 35 deg in the image and
    foreshortened to 0.6 across (turned ``bend`` deg more within 12 px of the centre point, where given).
    Returns the views, the true tracks of a 9 x 9 grid on it (3, 81, 2), their visibility with the centre point
    (40) lost in the current frame, and the search's reference data."""
    plane = texture(rng, 200, 200, 1.5).astype(np.float32)

    def turn(deg):
        a = np.radians(deg)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    motions = [(np.eye(2), [0.0, 0.0]), (np.eye(2), [3.0, 2.0]), (turn(35) @ np.diag([0.6, 1.0]), [60.0, 15.0])]
    grid = np.stack(np.meshgrid(np.arange(60, 141, 10.0), np.arange(60, 141, 10.0)), -1).reshape(-1, 2)

    def view(A, t):
        M = np.hstack([A, np.reshape(t, (2, 1))]).astype(np.float32)
        return cv2.warpAffine(plane, M, (200, 200), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    views = [view(A, t) for A, t in motions]
    uv = np.stack([grid @ A.T + t for A, t in motions]).astype(np.float32)
    if bend is not None:
        A = turn(bend) @ motions[2][0]
        near = np.linalg.norm(np.stack(np.mgrid[:200, :200][::-1], -1) - uv[2, 40], axis=-1) < 12
        views[2][near] = view(A, uv[2, 40] - A @ grid[40])[near]
    views = [np.clip(img, 0, 255).astype(np.uint8) for img in views]
    vis = np.ones(uv.shape[:2], bool)
    vis[2, 40] = False
    c = KltConfig()
    search = LostSearch(c, align.patches(views[0], uv[0], c.search_patch), neighbour_graph(uv[0], 32))
    return views, uv, vis, search


def test_a_lost_track_on_a_turned_face_is_found_by_its_warped_reference_patch(rng):
    """A point lost while its face turned is found where the neighbours that moved like it put it, by its
    reference patch warped as they moved."""
    views, truth, vis, search = turned_face(rng)
    uv = truth.copy()
    uv[2, 40] = np.nan
    found = search.find(views[2], 2, np.array([40]), np.array([1]), np.array([True]), uv, vis, 0)
    assert found.tolist() == [40] and vis[2, 40]
    np.testing.assert_allclose(uv[2, 40], truth[2, 40], atol=0.3)


@pytest.mark.parametrize("seed", range(5))
def test_a_lost_track_on_a_face_bent_beyond_its_neighbours_warp_is_found_once_the_warp_is_refined(seed):
    """The turned face with a bend: around the lost point it is turned 30 deg more than the neighbours' motion
    says. Their warp of the reference patch no longer matches there (the search fails without refining it);
    with the warp refined, the point is found."""
    views, truth, vis, search = turned_face(np.random.default_rng(seed), bend=30)
    uv = truth.copy()
    uv[2, 40] = np.nan
    lost = np.array([40]), np.array([1]), np.array([False])
    rigid = replace(search, config=KltConfig(search_warped_ncc=1.01))
    assert len(rigid.find(views[2], 2, *lost, uv.copy(), vis.copy(), 0)) == 0
    found = search.find(views[2], 2, *lost, uv, vis, 0)
    assert found.tolist() == [40] and vis[2, 40]
    np.testing.assert_allclose(uv[2, 40], truth[2, 40], atol=0.1)


def test_a_lost_track_whose_point_is_still_covered_is_not_found_elsewhere(rng):
    """The same search where something else covers the point in the current image: it finds nothing (no
    look-alike a few pixels off)."""
    views, uv, vis, search = turned_face(rng)
    x, y = np.round(uv[2, 40]).astype(int)
    views[2][y - 10 : y + 11, x - 10 : x + 11] = texture(rng, 21, 21, 1.5)
    found = search.find(views[2], 2, np.array([40]), np.array([1]), np.array([True]), uv, vis, 0)
    assert len(found) == 0 and not vis[2, 40]


def test_a_still_point_whose_track_was_dragged_off_is_found_where_it_was(rng):
    """A point of the still world, hidden for a while, whose track an occluder had dragged 25 px away before it
    was cut: its neighbours did not move like that, so nothing predicts where it is; the cameras are
    stationary, and its reference patch is found at its reference position. Not so for a track that was not
    seen mostly there (a link's point, whose reference position may show a look-alike later)."""
    scene = texture(rng, 200, 200, 1.5)
    grid = np.stack(np.meshgrid(np.arange(60, 141, 10.0), np.arange(60, 141, 10.0)), -1).reshape(-1, 2)
    uv = np.repeat(grid[None].astype(np.float32), 3, axis=0)  # ref 0, last seen 1, now 2: all still ...
    uv[1, 40] += [25.0, 5.0]  # ... but the centre point's track, dragged off when it was last seen
    vis = np.ones(uv.shape[:2], bool)
    vis[2, 40] = False
    uv[2, 40] = uv[1, 40]
    c = KltConfig()
    search = LostSearch(c, align.patches(scene, uv[0], c.search_patch), neighbour_graph(uv[0], 32))
    moving = search.find(scene, 2, np.array([40]), np.array([1]), np.array([False]), uv, vis, 0)
    assert len(moving) == 0 and not vis[2, 40]
    found = search.find(scene, 2, np.array([40]), np.array([1]), np.array([True]), uv, vis, 0)
    assert found.tolist() == [40] and vis[2, 40]
    np.testing.assert_allclose(uv[2, 40], grid[40], atol=0.05)


def test_lk_on_a_crop_around_a_few_points_finds_what_it_finds_on_the_whole_image(rng):
    img = texture(rng, 480, 640, 2.0)
    M = np.float32([[1.0, 0.02, 3.4], [-0.02, 1.0, -2.1]])  # a small turn and shift
    nxt = cv2.warpAffine(img, M, (640, 480), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    few = np.array([[300.0, 200.0], [320.5, 215.0], [290.0, 240.0]], np.float32)
    tracker = KltTracker()
    assert tracker._crop(img.shape, few) is not None
    assert tracker._crop(img.shape, np.array([[20.0, 20.0], [620.0, 460.0]])) is None  # spread: the whole image
    p1, ok = tracker._follow(img, nxt, few)
    whole = few.reshape(-1, 1, 2)
    q1, st, _ = cv2.calcOpticalFlowPyrLK(img, nxt, whole, None, **tracker._lk)
    truth = few @ M[:, :2].T + M[:, 2]
    assert ok.all() and (st.ravel() == 1).all()
    assert np.abs(p1 - q1.reshape(-1, 2)).max() < 0.01
    assert np.abs(p1 - truth).max() < 0.1
