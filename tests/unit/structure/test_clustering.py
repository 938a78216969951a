import numpy as np
import pytest

from services.structure.clustering import complete_linkage, condensed, quasi_cliques


def noisy_blocks(rng, sizes, p_missing=0.1, p_spurious=0.01):
    """q for blocks (bodies) whose within-block pairs fail the rigidity test with p_missing."""
    labels = np.repeat(np.arange(len(sizes)), sizes)
    same = labels[:, None] == labels[None]
    q = np.where(same, rng.uniform(0, 0.9, same.shape), 1.0)
    flip = rng.random(same.shape) < np.where(same, p_missing, p_spurious)
    q = np.where(flip & same, 0.9999, q)  # a rigid pair failing its test
    q = np.where(flip & ~same, 0.5, q)  # a non-rigid pair passing by chance
    q = np.triu(q, 1)
    q = q + q.T
    return q, labels


@pytest.mark.parametrize("gamma", [0.3, 0.5, 0.7, 0.9])
def test_quasi_cliques_recover_noisy_bodies_where_complete_linkage_splits(rng, gamma):
    q, truth = noisy_blocks(rng, [120, 60, 40], p_missing=0.04)
    qc = quasi_cliques(q, 0.99, gamma, min_size=5)
    assert qc.clusters == 3
    for b in range(3):
        members = truth[qc.labels == b]
        assert (members == members[0]).mean() > 0.97
    assert complete_linkage(q, 0.99, min_size=5).clusters > 3


def test_every_quasi_clique_satisfies_the_gamma_rule_and_bodies_are_disjoint(rng):
    q, _ = noisy_blocks(rng, [80, 50, 30], p_missing=0.25)
    gamma = 0.6
    qc = quasi_cliques(q, 0.99, gamma, min_size=5)
    adj = q < 0.99
    np.fill_diagonal(adj, False)
    for b in range(qc.clusters):
        members = np.flatnonzero(qc.labels == b)
        degree = adj[np.ix_(members, members)].sum(1)
        assert degree.min() >= gamma * (len(members) - 1)
    assert len(qc.labels) == len(q)  # one label per track: disjoint by construction


def test_max_missing_caps_the_failed_tests(rng):
    q, _ = noisy_blocks(rng, [60, 40], p_missing=0.2)
    qc = quasi_cliques(q, 0.99, 0.3, min_size=5, max_missing=5)
    adj = q < 0.99
    np.fill_diagonal(adj, False)
    for b in range(qc.clusters):
        members = np.flatnonzero(qc.labels == b)
        missing = len(members) - 1 - adj[np.ix_(members, members)].sum(1)
        assert missing.max() <= 5


def test_quasi_cliques_are_invariant_under_permutation(rng):
    q, _ = noisy_blocks(rng, [70, 40, 25])
    a = quasi_cliques(q, 0.99, 0.7).labels
    perm = rng.permutation(len(q))
    b = quasi_cliques(q[np.ix_(perm, perm)], 0.99, 0.7).labels
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    b = b[inv]
    # the same partition (labels may differ only by naming)
    pairs_a = a[:, None] == a[None]
    pairs_b = b[:, None] == b[None]
    assigned = (a >= 0) & (b >= 0)
    assert (a >= 0).sum() == (b >= 0).sum()
    np.testing.assert_array_equal(pairs_a[np.ix_(assigned, assigned)], pairs_b[np.ix_(assigned, assigned)])


def test_outliers_stay_unassigned(rng):
    q, _ = noisy_blocks(rng, [50, 40])
    q = np.pad(q, (0, 3), constant_values=1.0)  # three tracks rigid with nothing
    np.fill_diagonal(q, 0.0)
    labels = quasi_cliques(q, 0.99, 0.7, min_size=5).labels
    assert (labels[-3:] == -1).all()


def test_gamma_out_of_range_is_refused():
    with pytest.raises(ValueError, match="gamma"):
        quasi_cliques(np.zeros((4, 4)), 0.99, 0.0)


def test_condensed_is_scipys_condensed_form(rng):
    from scipy.spatial.distance import squareform

    q = rng.random((37, 37)).astype(np.float32)
    q = (q + q.T) / 2
    np.fill_diagonal(q, 0.0)
    c = condensed(q)
    assert c.dtype == np.float64 and np.array_equal(c, squareform(q.astype(np.float64), checks=False))
