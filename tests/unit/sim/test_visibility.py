import numpy as np

from services.sim.visibility import LinkView, link_views


def test_link_views_count_each_link_in_the_view_that_shows_most_of_it_and_its_depth_there():
    """Bodies 1 and 2 are one link (a child without a joint), body 3 another; the world's link is left out and a
    link no camera sees has 0 pixels and no depth."""
    links = ["world", "arm", "arm", "hand", "tool"]
    body = np.full((2, 4, 5), -1)
    body[0, 0, :3] = 1
    body[0, 1, :2] = 2  # 5 px of the arm in camera 0
    body[1, 0, :4] = 1  # 4 in camera 1
    body[1, 2, :] = 3  # the hand: 5 px in camera 1
    body[:, 3, 0] = 0  # the world
    depth = np.stack([np.full((4, 5), 1.5), np.full((4, 5), 4.0)]).astype(np.float32)
    depth[0, 1, :2] = 2.5  # the arm's part of body 2 farther in camera 0: the median of 1.5 x 3 and 2.5 x 2
    views = link_views(body, depth, links)
    assert views["arm"] == LinkView(5, 1.5) and views["hand"] == LinkView(5, 4.0)
    assert views["tool"].pixels == 0 and np.isnan(views["tool"].depth)
    assert set(views) == {"arm", "hand", "tool"}
