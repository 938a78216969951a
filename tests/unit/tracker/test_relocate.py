"""The gateway's relocation of reference points after a large motion: warped reference patches matched around
where a model puts them (:func:`match_warped`, :meth:`Relocator.recover`), on synthetic images with known motion."""

import cv2
import numpy as np

from services.tracker.klt import SPARSE, KltTracker
from services.tracker.relocate import RECOVER_RADIUS_PX, Relocator, match_warped
from tests.unit.tracker.test_klt import texture

ANGLE = 25.0  # deg: the reference image turned this far about its centre, too far for LK's unwarped patches


def turned(img, angle=ANGLE):
    """``img`` turned by ``angle`` deg about its centre, and the (2, 3) map from its pixels to the turned one's."""
    h, w = img.shape
    M = cv2.getRotationMatrix2D((w / 2, h / 2), angle, 1.0)
    return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT), M


def points(rng, n, h, w, margin=60):
    return np.stack([rng.uniform(margin, w - margin, n), rng.uniform(margin, h - margin, n)], 1).astype(np.float32)


def test_warped_patches_are_found_where_the_motion_took_them_and_unwarped_ones_are_not():
    rng = np.random.default_rng(0)
    ref = texture(rng, 240, 320, 2.0)
    img, M = turned(ref)
    q = points(rng, 60, 240, 320)
    truth = q @ M[:, :2].T + M[:, 2]
    off = rng.uniform(-0.6, 0.6, (len(q), 2)) * RECOVER_RADIUS_PX  # a first estimate's error
    A = np.broadcast_to(M[:, :2], (len(q), 2, 2))
    pos, ok = match_warped(ref, q, img, truth + off, A, 11)
    assert ok.mean() > 0.75, ok.mean()
    assert np.median(np.linalg.norm(pos[ok] - truth[ok], axis=1)) < 0.75
    _, ok_unwarped = match_warped(ref, q, img, truth + off, np.broadcast_to(np.eye(2), (len(q), 2, 2)), 11)
    assert ok_unwarped.mean() < 0.5 * ok.mean()


def test_a_repeating_texture_gives_no_match():
    """Where a look-alike is within reach, the match is refused rather than guessed."""
    rng = np.random.default_rng(1)
    tile = texture(rng, 16, 16, 1.5)
    ref = np.tile(tile, (15, 20))
    q = points(rng, 40, 240, 320)
    _, ok = match_warped(ref, q, ref, q + 5, np.broadcast_to(np.eye(2), (len(q), 2, 2)), 11)
    assert not ok.any()


def test_recover_finds_the_lost_points_the_model_places():
    rng = np.random.default_rng(2)
    ref_img = texture(rng, 240, 320, 2.0)
    img, M = turned(ref_img)
    relocator = Relocator(KltTracker(SPARSE))
    q = points(rng, 50, 240, 320)
    ref = relocator.reference(np.repeat(ref_img[..., None], 3, 2), q)
    first = relocator.relocate(ref, img, q)  # from the reference pixels: the turn is too large for most points
    # (and some of the few it keeps are look-alikes tens of pixels off: what the first estimate must outvote)
    truth = q @ M[:, :2].T + M[:, 2]
    guess = truth + rng.uniform(-8, 8, truth.shape)
    A = np.broadcast_to(M[:, :2], (len(q), 2, 2)).astype(np.float32)
    again = relocator.recover(ref, first, guess, A, np.ones(len(q), bool))
    assert again.visible.sum() >= 0.8 * len(q) > 2 * first.visible.sum(), (first.visible.sum(), again.visible.sum())
    new = again.visible & ~first.visible
    err = np.linalg.norm(again.uv[new] - truth[new], axis=1)
    assert np.median(err) < 0.3 and np.percentile(err, 95) < 1.0, err
    only = relocator.recover(ref, first, guess, A, np.arange(len(q)) < 10)  # only the points asked for
    assert not (only.visible[10:] & ~first.visible[10:]).any()
