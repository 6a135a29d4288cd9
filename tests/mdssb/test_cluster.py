import numpy as np
import oracle
import pytest

from mdssb._cluster import assign, consolidate, leader_cluster
from mdssb._segment import mean_centre, mse, pairwise_mse, segment


def test_segment_drops_the_short_tail():
    x = np.arange(250 * 2, dtype=float).reshape(250, 2)
    s = segment(x, 100)
    assert s.shape == (2, 100, 2)
    np.testing.assert_array_equal(s[1, 0], x[100])
    assert segment(x[:99], 100).shape == (0, 100, 2)
    with pytest.raises(ValueError, match="features"):
        segment(np.zeros(10), 5)


def test_mse_is_the_papers_equation_on_mean_centred_segments():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 100, 3))
    a, b = mean_centre(a), mean_centre(b)
    expected = sum((a[p, d] - b[p, d]) ** 2 for p in range(100) for d in range(3)) / 300
    assert mse(a, b) == pytest.approx(expected)
    # An offset does not matter after mean-centring: only the shape is compared.
    assert mse(mean_centre(a + 5.0), a) == pytest.approx(0.0, abs=1e-20)
    many = rng.normal(size=(7, 100, 3))
    d = pairwise_mse(many, many[:3])
    np.testing.assert_allclose(d[4, 1], mse(many[4], many[1]))
    assert (pairwise_mse(many).diagonal() >= 0).all()


def _shapes(n, rng, noise=0.01):
    """Segments of three shapes (ramp up, ramp down, flat) with noise, in a fixed order."""
    ramp = np.linspace(-1, 1, 50)[:, None] * np.array([[0.2, 0.0]])
    kinds = rng.integers(0, 3, n)
    base = np.stack([ramp, -ramp, np.zeros_like(ramp)])
    return mean_centre(base[kinds] + rng.normal(0, noise, (n, 50, 2))), kinds


def test_leader_clustering_recovers_well_separated_shapes():
    rng = np.random.default_rng(1)
    segs, kinds = _shapes(300, rng)
    means, counts, labels = leader_cluster(segs, m_sim=0.002)
    assert len(means) == 3 and counts.sum() == 300
    # One cluster per shape, in order of first appearance.
    first = [kinds[np.argmax(labels == k)] for k in range(3)]
    assert sorted(first) == [0, 1, 2]
    for k in range(3):
        assert len(set(kinds[labels == k])) == 1
        np.testing.assert_allclose(means[k], segs[labels == k].mean(axis=0), atol=1e-12)


def test_leader_clustering_follows_the_paper_rule_step_by_step():
    a = np.zeros((1, 4, 1))
    s = np.concatenate([a, a + np.array([[[0.0], [0.0], [0.0], [1.0]]]), a])
    means, counts, labels = leader_cluster(s, m_sim=0.3)
    # Second segment is 0.25 away from the first cluster: joins it and moves its mean.
    assert labels.tolist() == [0, 0, 0] and counts.tolist() == [3]
    means, counts, labels = leader_cluster(s, m_sim=0.2)
    assert labels.tolist() == [0, 1, 0]


def test_consolidation_merges_close_means_and_drops_small_clusters():
    means = np.array([[[0.0]], [[0.1]], [[1.0]], [[3.0]]])
    counts = np.array([4, 2, 5, 1])
    merged, sizes, mapping = consolidate(means, counts, m_sim=0.05, min_cluster_size=2)
    assert sizes.tolist() == [6, 5]
    np.testing.assert_allclose(merged[0], [[(0.0 * 4 + 0.1 * 2) / 6]])
    assert mapping.tolist() == [0, 0, 1, -1]


def test_consolidation_merges_closest_pair_first():
    means = np.array([[[0.0]], [[0.2]], [[0.25]]])
    merged, sizes, mapping = consolidate(means, [1, 1, 1], m_sim=0.01, min_cluster_size=1)
    # 0.2 and 0.25 merge (distance 0.0025) first; 0.0 is then 0.05 away: stays apart.
    assert mapping.tolist() == [0, 1, 1] and sizes.tolist() == [1, 2]


@pytest.mark.parametrize("seed", range(40))
def test_consolidation_merges_exactly_as_the_whole_matrix_search(seed):
    # The consolidation keeps each row's nearest cluster instead of searching the whole
    # matrix per merge; it must merge the same pairs in the same order, ties included.
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 80))
    if seed % 3 == 0:  # a few distinct values: many equal distances
        means = rng.integers(0, 4, size=(k, 3, 2)).astype(float)
    elif seed % 3 == 1:  # groups of near copies, as shards of one library give
        means = (np.repeat(rng.normal(size=(k // 4 + 1, 3, 2)), 4, axis=0)[:k]
                 + rng.normal(size=(k, 3, 2)) * 0.05)
    else:
        means = rng.normal(size=(k, 3, 2))
    counts = rng.integers(1, 6, size=k)
    m_sim = float(rng.choice([0.01, 0.1, 0.5, 1.0, 5.0]))
    got = consolidate(means, counts, m_sim, min_cluster_size=2)
    want = oracle.consolidate(means, counts, m_sim, min_cluster_size=2)
    # Bit for bit: both compute every distance and merged mean with the same calls on
    # arrays of the same shapes; only the search for the closest pair differs, so equal
    # merges in equal order give equal numbers.
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def test_assign_marks_far_segments_as_outliers():
    means = np.array([[[0.0], [0.0]]])
    segs = np.array([[[0.0], [0.05]], [[1.0], [-1.0]]])
    labels, dist = assign(segs, means, m_sim=0.01)
    assert labels.tolist() == [0, -1]
    assert dist[1] == pytest.approx(1.0)
    labels, dist = assign(segs, means[:0], m_sim=0.01)
    assert labels.tolist() == [-1, -1] and np.isinf(dist).all()
