"""Merging rigidly joined bodies."""

import numpy as np

from services.structure.chain import union_rigid


def _groups(labels):
    return sorted(sorted(np.flatnonzero(labels == g).tolist()) for g in range(labels.max() + 1))


def test_rigid_pairs_merge_transitively():
    assert _groups(union_rigid(5, [(0, 1), (3, 4), (1, 2)])) == [[0, 1, 2], [3, 4]]


def test_a_body_rigid_with_two_bodies_kept_apart_joins_the_first_it_is_offered():
    # 2 is rigid with 0 and with 1 (best fit first), 0 and 1 move against each other
    assert _groups(union_rigid(3, [(1, 2), (0, 2)], apart=[(0, 1)])) == [[0], [1, 2]]
    assert _groups(union_rigid(3, [(0, 2), (1, 2)], apart=[(0, 1)])) == [[0, 2], [1]]


def test_groups_kept_apart_stay_apart_through_later_merges():
    # 0 and 3 move against each other; 0-1 and 3-2 merge first, so 1-2 would join them through their groups
    labels = union_rigid(5, [(0, 1), (2, 3), (1, 2), (3, 4), (4, 0)], apart=[(0, 3)])
    assert _groups(labels) == [[0, 1], [2, 3, 4]]
