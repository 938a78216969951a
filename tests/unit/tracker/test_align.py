"""The patch-alignment kernel on inputs that have broken it."""

import numpy as np

from services.tracker import align


def test_an_alignment_whose_patch_falls_off_the_image_ends_with_a_zero_score():
    """A lost track's search once started from a wild neighbour fit: a singular warp hundreds of pixels off
    the image, every sample the replicated border. The normal matrix of the Gauss-Newton step then rounded to
    zero and the step divided by it (a ZeroDivisionError that ended the whole tracking run)."""
    corner = np.array(  # the bottom-left corner of the camera image it happened in
        [
            [36, 77, 125, 175, 189, 197, 197, 199],
            [44, 74, 110, 124, 138, 152, 170, 187],
            [26, 45, 59, 73, 86, 111, 147, 175],
            [13, 12, 12, 21, 50, 104, 151, 190],
            [12, 12, 12, 25, 76, 128, 180, 199],
            [12, 12, 21, 73, 125, 176, 199, 199],
            [12, 17, 69, 120, 172, 199, 199, 199],
            [13, 64, 117, 168, 199, 199, 199, 199],
        ],
        np.uint8,
    )
    reference = np.array(
        [
            [92, 100, 116, 126, 126, 126, 107],
            [56, 55, 92, 126, 126, 126, 99],
            [67, 61, 75, 88, 103, 117, 115],
            [83, 97, 75, 53, 70, 103, 124],
            [87, 124, 89, 56, 59, 84, 105],
            [82, 124, 110, 94, 82, 71, 61],
            [78, 120, 126, 126, 111, 71, 32],
        ],
        np.float32,
    )[None]
    start = np.array([[-400.0, 300.0]])
    pos, score = align.anchor(corner, start, np.array([[[70.0, -50.0], [-35.0, 25.0]]]), reference, 8)
    np.testing.assert_allclose(pos, start)
    assert score.tolist() == [0.0]
