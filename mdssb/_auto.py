"""Choosing the similarity threshold from the data (``m_sim="auto"``) and its stability.

The study tuned ``m_sim`` by hand and names that as a limitation. The rule here:

1. Take up to ``max_segments`` mean-centred segments (an even subsample keeps the
   cost bounded) and their pairwise MSE.
2. Try thresholds spaced evenly on a log scale between the 1st and 50th percentile of
   those distances: below the 1st nearly every segment is its own cluster, above the
   median one cluster swallows most motions.
3. For each, run the same leader clustering, consolidation and re-assignment as the
   fit, and score the labelling by its silhouette (on the MSE, outliers left out)
   times the share of segments it labels. The silhouette rewards clusters that are
   tight and apart; the coverage factor stops it from winning by declaring the hard
   segments outliers.
4. Keep the best-scoring threshold (ties: the larger one, fewer clusters).

Stability is reported two ways: the adjusted Rand index between the chosen labelling
and those at the neighbouring thresholds (x0.8 and x1.25), and between the full fit
and fits on bootstrap resamples of the extractions (each resample's clusters label
every original segment).
"""

from __future__ import annotations

import numpy as np
from scipy.special import comb

from ._cluster import assign, consolidate, leader_cluster
from ._segment import pairwise_mse

__all__ = ["adjusted_rand_index", "cluster_segments", "choose_m_sim", "stability"]


def adjusted_rand_index(a, b) -> float:
    """Adjusted Rand index of two labellings of the same items (1 = identical, ~0 = chance).

    Every distinct value is a class, -1 included.
    """
    a = np.asarray(a).ravel()
    b = np.asarray(b).ravel()
    if a.shape != b.shape:
        raise ValueError(f"labels: lengths differ ({a.size} and {b.size})")
    n = a.size
    if n < 2:
        return 1.0
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1), dtype=np.int64)
    np.add.at(table, (ia, ib), 1)
    pairs = comb(table, 2).sum()
    rows = comb(table.sum(axis=1), 2).sum()
    cols = comb(table.sum(axis=0), 2).sum()
    expected = rows * cols / comb(n, 2)
    best = (rows + cols) / 2
    if best == expected:  # both labellings put everything in one class (or all apart)
        return 1.0
    return float((pairs - expected) / (best - expected))


def cluster_segments(segments, m_sim: float, min_cluster_size: int):
    """Leader clustering, consolidation and re-assignment: the fit's clustering stage.

    Returns
    -------
    means : ndarray, shape (K, l_seg, D)
    sizes : ndarray of int, shape (K,)
        Members of each cluster before re-assignment.
    labels, distances : ndarray, shape (N,)
    """
    means, counts, _ = leader_cluster(segments, m_sim)
    means, sizes, _ = consolidate(means, counts, m_sim, min_cluster_size)
    labels, distances = assign(segments, means, m_sim)
    return means, sizes, labels, distances


def _silhouette(distances: np.ndarray, labels: np.ndarray) -> float:
    keep = labels >= 0
    if keep.sum() < 3:
        return -1.0
    d = distances[np.ix_(keep, keep)]
    lab = np.unique(labels[keep], return_inverse=True)[1]
    k = lab.max() + 1
    if k < 2:
        return -1.0
    onehot = np.zeros((len(lab), k))
    onehot[np.arange(len(lab)), lab] = 1.0
    sizes = onehot.sum(axis=0)
    sums = d @ onehot
    own = sums[np.arange(len(lab)), lab] / np.maximum(sizes[lab] - 1, 1)
    other = sums / sizes
    other[np.arange(len(lab)), lab] = np.inf
    nearest = other.min(axis=1)
    s = (nearest - own) / np.maximum(np.maximum(own, nearest), 1e-300)
    s[sizes[lab] == 1] = 0.0  # the usual convention for singletons
    return float(s.mean())


def _subsample(n: int, limit: int) -> np.ndarray:
    # An even stride keeps the fixed clustering order and every part of every recording.
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(np.int64))


def choose_m_sim(
    segments, min_cluster_size: int = 3, n_candidates: int = 24, max_segments: int = 1500
):
    """Choose ``m_sim`` for mean-centred segments by the rule in this module's docstring.

    Returns
    -------
    m_sim : float
    table : dict
        ``candidates``, ``scores``, ``silhouette``, ``coverage`` and ``n_clusters``,
        one entry per candidate threshold, for reporting.
    """
    s = np.asarray(segments, dtype=np.float64)
    if len(s) < 3:
        raise ValueError("m_sim='auto': needs at least 3 segments to choose a threshold")
    sample = s[_subsample(len(s), max_segments)]
    d = pairwise_mse(sample)
    upper = d[np.triu_indices(len(sample), 1)]
    upper = upper[upper > 0]
    if upper.size == 0:
        raise ValueError("m_sim='auto': all segments are identical; set m_sim explicitly")
    lo, hi = np.percentile(upper, [1, 50])
    candidates = np.geomspace(max(lo, hi * 1e-6), hi, n_candidates)
    table = {k: [] for k in ("candidates", "scores", "silhouette", "coverage", "n_clusters")}
    min_size = max(1, min(min_cluster_size, len(sample) // 50))
    for m in candidates:
        means, _, labels, _ = cluster_segments(sample, float(m), min_size)
        sil = _silhouette(d, labels)
        coverage = float(np.mean(labels >= 0))
        table["candidates"].append(float(m))
        table["silhouette"].append(sil)
        table["coverage"].append(coverage)
        table["scores"].append(sil * coverage if sil > 0 else sil)
        table["n_clusters"].append(int(len(means)))
    scores = np.asarray(table["scores"])
    best = int(np.flatnonzero(scores >= scores.max() - 1e-12)[-1])
    return float(candidates[best]), table


def stability(
    segments_per_extraction, m_sim: float, min_cluster_size: int, labels,
    n_bootstrap: int = 10, random_state=0,
) -> dict:
    """How much the labelling moves with the threshold and with the sample of extractions.

    Parameters
    ----------
    segments_per_extraction : list of ndarray, shape (n_k, l_seg, D)
        Mean-centred segments of each extraction, in fit order.
    m_sim, min_cluster_size : as in the fit.
    labels : ndarray, shape (N,)
        The fit's labels of all segments, concatenated.

    Returns
    -------
    dict
        ``neighbour_ari`` ({"x0.8": .., "x1.25": ..}), ``bootstrap_ari`` (list),
        ``bootstrap_ari_mean``, ``bootstrap_ari_std``.
    """
    everything = np.concatenate(segments_per_extraction)
    out = {"neighbour_ari": {}}
    for factor in (0.8, 1.25):
        _, _, other, _ = cluster_segments(everything, m_sim * factor, min_cluster_size)
        out["neighbour_ari"][f"x{factor:g}"] = adjusted_rand_index(labels, other)
    rng = np.random.default_rng(random_state)
    n = len(segments_per_extraction)
    scores = []
    for _ in range(n_bootstrap):
        # Sorted indices keep the fit's order rule: extractions in id order.
        pick = np.sort(rng.integers(0, n, n))
        resample = np.concatenate([segments_per_extraction[i] for i in pick])
        means, _, _, _ = cluster_segments(resample, m_sim, min_cluster_size)
        relabelled, _ = assign(everything, means, m_sim)
        scores.append(adjusted_rand_index(labels, relabelled))
    out["bootstrap_ari"] = scores
    out["bootstrap_ari_mean"] = float(np.mean(scores)) if scores else float("nan")
    out["bootstrap_ari_std"] = float(np.std(scores)) if scores else float("nan")
    return out
