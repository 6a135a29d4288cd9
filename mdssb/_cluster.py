"""Leader clustering, consolidation and re-assignment (SPEC section 4, MDSSB steps 3-4)."""

from __future__ import annotations

import numpy as np

from ._segment import pairwise_mse

__all__ = ["leader_cluster", "consolidate", "assign"]


def leader_cluster(segments, m_sim: float):
    """Cluster mean-centred segments in the order given, the paper's way.

    Each segment joins the nearest cluster whose running mean is closer than ``m_sim``
    (and updates that mean), or else starts a new cluster.

    Parameters
    ----------
    segments : array_like, shape (N, l_seg, D)
        Mean-centred segments in the fixed order (extractions in id order, segments in
        time order).
    m_sim : float
        Similarity threshold on the MSE.

    Returns
    -------
    means : ndarray, shape (K, l_seg, D)
    counts : ndarray of int, shape (K,)
    labels : ndarray of int, shape (N,)
        Cluster of each segment at the time it was placed.
    """
    s = np.asarray(segments, dtype=np.float64)
    n, shape = len(s), s.shape[1:]
    flat = s.reshape(n, -1)
    width = flat.shape[1] if n else 0
    capacity = 16
    means = np.empty((capacity, width))
    norms = np.empty(capacity)
    counts = np.zeros(capacity, dtype=np.int64)
    labels = np.empty(n, dtype=np.int64)
    sq = np.einsum("ij,ij->i", flat, flat)
    k = 0
    limit = m_sim * width  # compare sums of squares: saves a division per segment
    for i in range(n):
        x = flat[i]
        if k:
            d = norms[:k] + sq[i] - 2.0 * (means[:k] @ x)
            j = int(np.argmin(d))
            if d[j] < limit:
                counts[j] += 1
                means[j] += (x - means[j]) / counts[j]
                norms[j] = means[j] @ means[j]
                labels[i] = j
                continue
        if k == capacity:
            capacity *= 2
            means = np.resize(means, (capacity, width))
            norms = np.resize(norms, capacity)
            counts = np.concatenate([counts, np.zeros(capacity - k, dtype=np.int64)])
        means[k], norms[k], counts[k] = x, sq[i], 1
        labels[i] = k
        k += 1
    return means[:k].reshape((k, *shape)), counts[:k].copy(), labels


def consolidate(means, counts, m_sim: float, min_cluster_size: int = 3):
    """Merge clusters whose means are closer than ``m_sim``, then drop small ones.

    The closest pair is merged first (count-weighted mean) until no pair is closer than
    ``m_sim``. Clusters with fewer than ``min_cluster_size`` members are then dropped
    (their segments become outliers at re-assignment).

    Returns
    -------
    means : ndarray, shape (K', l_seg, D)
        Surviving means, in the order of their earliest member cluster.
    counts : ndarray of int, shape (K',)
    mapping : ndarray of int, shape (K,)
        New index of each input cluster, -1 if dropped.
    """
    means = np.array(means, dtype=np.float64)
    counts = np.array(counts, dtype=np.float64)
    k = len(means)
    owner = np.arange(k)
    if k > 1:
        d = pairwise_mse(means)
        np.fill_diagonal(d, np.inf)
        active = np.ones(k, dtype=bool)
        while True:
            flat = int(np.argmin(d))
            i, j = divmod(flat, k)
            if not d[i, j] < m_sim:
                break
            i, j = min(i, j), max(i, j)
            total = counts[i] + counts[j]
            means[i] = (counts[i] * means[i] + counts[j] * means[j]) / total
            counts[i], counts[j] = total, 0
            active[j] = False
            owner[owner == j] = i
            d[j, :] = d[:, j] = np.inf
            row = pairwise_mse(means[i : i + 1], means[active])[0]
            d[i, active] = row
            d[active, i] = row
            d[i, i] = np.inf
    survivors = [c for c in range(k) if owner[c] == c and counts[c] >= min_cluster_size]
    new_index = np.full(k, -1, dtype=np.int64)
    new_index[survivors] = np.arange(len(survivors))
    mapping = new_index[owner]
    return means[survivors], counts[survivors].astype(np.int64), mapping


def assign(segments, means, m_sim: float, chunk: int = 4096):
    """Label each segment with its nearest cluster if closer than ``m_sim``, else -1.

    The same rule serves the batch re-assignment, `MDSSB.predict` and the live labeller.

    Returns
    -------
    labels : ndarray of int, shape (N,)
    distances : ndarray, shape (N,)
        MSE to the nearest cluster mean (inf when there are no clusters).
    """
    s = np.asarray(segments, dtype=np.float64)
    n = len(s)
    labels = np.full(n, -1, dtype=np.int64)
    distances = np.full(n, np.inf)
    if n == 0 or len(means) == 0:
        return labels, distances
    for lo in range(0, n, chunk):
        d = pairwise_mse(s[lo : lo + chunk], means)
        nearest = np.argmin(d, axis=1)
        best = d[np.arange(len(d)), nearest]
        distances[lo : lo + chunk] = best
        labels[lo : lo + chunk] = np.where(best < m_sim, nearest, -1)
    return labels, distances
