"""Leader clustering, consolidation and re-assignment: the clustering steps of MDSSB.

The rules, and what the paper leaves open, are in docs/algorithm.md.
"""

from __future__ import annotations

import numpy as np

from ._segment import pairwise_mse

__all__ = ["leader_cluster", "consolidate", "assign"]


def leader_cluster(segments, m_sim: float):
    """Cluster represented segments (mean-centred, by default) in the order given, the
    paper's way.

    Each segment joins the nearest cluster whose running mean is closer than ``m_sim``
    (and updates that mean), or else starts a new cluster.

    Parameters
    ----------
    segments : array_like, shape (N, rows, D), or an iterable of such arrays
        Represented segments in the fixed order (extractions in id order, segments in
        time order). An iterable (one array per extraction, say) is consumed chunk by
        chunk, so a large library never has to sit in memory twice.
    m_sim : float
        Similarity threshold on the MSE.

    Returns
    -------
    means : ndarray, shape (K, rows, D)
    counts : ndarray of int, shape (K,)
    labels : ndarray of int, shape (N,)
        Cluster of each segment at the time it was placed.

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._cluster import leader_cluster
    >>> segments = np.array([[[0.0], [0.0]], [[0.05], [0.0]], [[1.0], [-1.0]]])
    >>> means, counts, labels = leader_cluster(segments, m_sim=0.01)
    >>> counts.tolist(), labels.tolist()
    ([2, 1], [0, 0, 1])
    """
    chunks = [segments] if isinstance(segments, np.ndarray) else segments
    state = None
    labels = []
    for chunk in chunks:
        chunk = np.asarray(chunk, dtype=np.float64)
        if state is None:
            state = _Leader(chunk.shape[1:], m_sim)
        labels.append(state.add(chunk))
    if state is None:
        raise ValueError("segments: nothing to cluster")
    k = state.k
    means = state.means[:k].reshape((k, *state.shape))
    labels = np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64)
    return means, state.counts[:k].copy(), labels


class _Leader:
    """Running state of the leader clustering: means, their squared norms, counts."""

    def __init__(self, shape, m_sim: float):
        self.shape = tuple(shape)
        self.width = int(np.prod(self.shape))
        self.limit = m_sim * self.width  # compare sums of squares: no division per segment
        self.k = 0
        self.means = np.empty((16, self.width))
        self.norms = np.empty(16)
        self.counts = np.zeros(16, dtype=np.int64)

    def _grow(self):
        capacity = 2 * len(self.means)
        self.means = np.resize(self.means, (capacity, self.width))
        self.norms = np.resize(self.norms, capacity)
        self.counts = np.concatenate([self.counts, np.zeros(capacity - self.k, dtype=np.int64)])

    def add(self, segments: np.ndarray) -> np.ndarray:
        flat = segments.reshape(len(segments), -1)
        if flat.shape[1] != self.width:
            raise ValueError(f"segments: shape {segments.shape[1:]} differs from {self.shape}")
        labels = np.empty(len(flat), dtype=np.int64)
        sq = np.einsum("ij,ij->i", flat, flat)
        means, norms, counts = self.means, self.norms, self.counts
        for i in range(len(flat)):
            x, k = flat[i], self.k
            if k:
                d = norms[:k] + sq[i] - 2.0 * (means[:k] @ x)
                j = int(np.argmin(d))
                if d[j] < self.limit:
                    counts[j] += 1
                    means[j] += (x - means[j]) / counts[j]
                    norms[j] = means[j] @ means[j]
                    labels[i] = j
                    continue
            if k == len(means):
                self._grow()
                means, norms, counts = self.means, self.norms, self.counts
            means[k], norms[k], counts[k] = x, sq[i], 1
            labels[i] = k
            self.k += 1
        return labels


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

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._cluster import consolidate
    >>> means = np.array([[[0.0]], [[0.05]], [[1.0]]])
    >>> merged, counts, mapping = consolidate(means, [2, 2, 1], m_sim=0.01, min_cluster_size=2)
    >>> counts.tolist(), mapping.tolist()  # the first two merged, the small third dropped
    ([4], [0, 0, -1])
    """
    means = np.array(means, dtype=np.float64)
    counts = np.array(counts, dtype=np.float64)
    k = len(means)
    owner = np.arange(k)
    if k > 1:
        d = pairwise_mse(means)
        np.fill_diagonal(d, np.inf)
        active = np.ones(k, dtype=bool)
        # Each row's smallest distance and its first column: the closest pair is then
        # found in O(k), not O(k^2), per merge. Ties go to the first row, then the first
        # column, as a row-major argmin over the whole matrix would have them.
        nearest = np.argmin(d, axis=1)
        closest = d[np.arange(k), nearest]
        while True:
            i = int(np.argmin(closest))
            j = int(nearest[i])
            if not closest[i] < m_sim:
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
            closest[j] = np.inf
            # Rows whose nearest was j, or was i and is now farther, search again; every
            # other row only compares its nearest with the merged cluster.
            column = d[:, i]
            stale = active & ((nearest == j) | ((nearest == i) & (column > closest)))
            stale[i] = True
            rows = np.flatnonzero(stale)
            nearest[rows] = np.argmin(d[rows], axis=1)
            closest[rows] = d[rows, nearest[rows]]
            better = active & ~stale & ((column < closest)
                                        | ((column == closest) & (i < nearest)))
            nearest[better] = i
            closest[better] = column[better]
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

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb._cluster import assign
    >>> means = np.array([[[0.0], [0.0]]])
    >>> labels, distances = assign([[[0.0], [0.05]], [[1.0], [-1.0]]], means, m_sim=0.01)
    >>> labels.tolist(), distances.round(6).tolist()
    ([0, -1], [0.00125, 1.0])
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
