import numpy as np

from services.sim.visibility import link_pixels


def test_link_pixels_counts_each_link_in_the_view_that_shows_most_of_it():
    """Bodies 1 and 2 are one link (a child without a joint), body 3 another; the world's link is left out and a
    link no camera sees has 0."""
    links = ["world", "arm", "arm", "hand", "tool"]
    body = np.full((2, 4, 5), -1)
    body[0, 0, :3] = 1
    body[0, 1, :2] = 2  # 5 px of the arm in camera 0
    body[1, 0, :4] = 1  # 4 in camera 1
    body[1, 2, :] = 3  # the hand: 5 px in camera 1
    body[:, 3, 0] = 0  # the world
    assert link_pixels(body, links) == {"arm": 5, "hand": 5, "tool": 0}
