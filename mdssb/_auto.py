"""Choosing the similarity threshold from the data (``m_sim="auto"``) and its stability.

The study tuned ``m_sim`` by hand and names that as a limitation. The rule here has no
free constant: ``m_sim`` is the median energy (mean square) of the represented
segments (the paper's mean-centred ones by default; a spectrum's about the library's
mean spectrum). The MSE of a segment to a still, flat shape is its own energy, so this says:
two segments are the same movement when what differs between them is smaller than a
typical segment's whole movement. It scales with the data (ten times the amplitude
gives a hundred times the threshold, the same clusters), and unlike a threshold picked
by a clustering score it does not drift with the number of recordings: the median of a
library's segments is a stable statistic. (A clustering score such as the best
silhouette times coverage over a grid of thresholds is flat over two decades of
thresholds on the synthetic libraries, so its choice jumps between 3 and 86 clusters
with the library; see docs/algorithm.md.)

Stability is reported two ways: the adjusted Rand index between the chosen labelling
and those at neighbouring thresholds (x0.5, x0.8, x1.25, x2), and between the fit and
fits on bootstrap resamples of the extractions (each resample's clusters label every
original segment).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import comb

from ._cluster import assign, consolidate, leader_cluster
from ._errors import InputError

__all__ = [
    "adjusted_rand_index", "cluster_segments", "leader_cluster_shards", "shard_bounds",
    "segment_energy", "choose_m_sim", "stability",
]

#: Threshold factors at which the stability report re-clusters.
NEIGHBOURS = (0.5, 0.8, 1.25, 2.0)


def adjusted_rand_index(a, b) -> float:
    """Adjusted Rand index of two labellings of the same items (1 = identical, ~0 = chance).

    Every distinct value is a class, -1 included.

    Examples
    --------
    >>> from mdssb import adjusted_rand_index
    >>> adjusted_rand_index([0, 0, 1, 1], [5, 5, 7, 7])  # the same partition, other names
    1.0
    >>> round(adjusted_rand_index([0, 0, 1, 1], [0, 1, 0, 1]), 3)
    -0.5
    """
    a = np.asarray(a).ravel()
    b = np.asarray(b).ravel()
    if a.shape != b.shape:
        raise InputError("labels", f"lengths differ ({a.size} and {b.size})")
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


def cluster_segments(segments, m_sim: float, min_cluster_size: int, shards=None, map_=map):
    """Leader clustering, consolidation and re-assignment: the fit's clustering stage.

    Parameters
    ----------
    segments : ndarray, shape (N, rows, D), or callable
        Represented segments, or a callable returning a fresh iterable of such arrays
        (one per extraction, in fit order): it is read twice, so a large library never
        has to sit in memory whole.
    m_sim, min_cluster_size : as for `MDSSB`.
    shards : list of iterables, optional
        The same segments cut into contiguous shards of extractions (each an iterable
        of per-extraction arrays, read once). Each shard is then leader clustered alone
        (`leader_cluster_shards`) and the consolidation merges the shards' clusters by
        its own rule; the re-assignment reads ``segments`` as usual.
    map_ : callable
        Runs the shards (``map`` by default; an executor's map runs them in parallel,
        and then each shard must be picklable).

    Returns
    -------
    means : ndarray, shape (K, rows, D)
    sizes : ndarray of int, shape (K,)
        Members of each cluster before re-assignment.
    labels, distances : ndarray, shape (N,)
    """
    chunks = segments if callable(segments) else (lambda: [segments])
    if shards is not None:
        means, counts = leader_cluster_shards(shards, m_sim, map_)
    else:
        means, counts, _ = leader_cluster(chunks(), m_sim)
    means, sizes, _ = consolidate(means, counts, m_sim, min_cluster_size)
    assigned = [assign(chunk, means, m_sim) for chunk in chunks()]
    labels = np.concatenate([a for a, _ in assigned])
    distances = np.concatenate([d for _, d in assigned])
    return means, sizes, labels, distances


def shard_bounds(n_extractions: int, n_shards: int) -> list[tuple[int, int]]:
    """``[a, b)`` of each of at most ``n_shards`` contiguous, near-equal shards."""
    n = max(min(int(n_shards), n_extractions), 1)
    bounds = np.linspace(0, n_extractions, n + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def leader_cluster_shards(shards, m_sim: float, map_=map) -> tuple[np.ndarray, np.ndarray]:
    """Leader-cluster each shard alone; all the shards' means and counts, in shard order.

    Each shard is the paper's leader clustering over its own extractions, so the
    shards can run anywhere (``map_`` may be an executor's map); `consolidate` then
    merges clusters of different shards closer than ``m_sim``, with the paper's own
    rule, exactly as it merges clusters of one sequential pass.
    """
    results = list(map_(functools.partial(_leader_means, m_sim=m_sim), shards))
    if not results:
        raise ValueError("segments: nothing to cluster")
    return (np.concatenate([means for means, _ in results]),
            np.concatenate([counts for _, counts in results]))


def _leader_means(chunks, m_sim: float):
    means, counts, _ = leader_cluster(chunks, m_sim)
    return means, counts


def segment_energy(segments, centre=None) -> np.ndarray:
    """Mean square of each represented segment about ``centre`` (its MSE to it).

    Without a centre, the MSE to a flat, still segment: the centre of the shape
    representations. A spectrum's magnitudes are never negative, so the still segment
    is a corner of the library's cloud, not its centre; there the centre is the
    library's mean spectrum (`mdssb._represent.learn_representation`).
    """
    s = np.asarray(segments, dtype=np.float64)
    if centre is not None:
        s = s - centre
    return np.mean(s * s, axis=(-2, -1))


def choose_m_sim(energies, about: str = "the still segment") -> tuple[float, dict]:
    """The median segment energy, with the quantiles reported alongside.

    Parameters
    ----------
    energies : array_like
        `segment_energy` of every segment of the library.
    about : str
        What the energies were measured from, for the report.

    Returns
    -------
    m_sim : float
    report : dict
        ``rule``, ``energy_about``, ``median_energy`` and ``energy_quantiles`` (5, 25, 50,
        75, 95%).

    Examples
    --------
    >>> from mdssb._auto import choose_m_sim
    >>> m_sim, report = choose_m_sim([0.1, 0.2, 0.4])
    >>> m_sim, report["rule"]
    (0.2, 'median segment energy')
    """
    e = np.asarray(energies, dtype=np.float64)
    if e.size == 0:
        raise ValueError("m_sim='auto': needs at least one segment")
    m_sim = float(np.median(e))
    if not m_sim > 0:
        raise InputError(
            "m_sim", "'auto' cannot choose: more than half of the segments are perfectly "
            "flat; set m_sim explicitly"
        )
    quantiles = np.percentile(e, [5, 25, 50, 75, 95])
    return m_sim, {
        "rule": "median segment energy",
        "energy_about": about,
        "median_energy": m_sim,
        "energy_quantiles": {f"q{q}": float(v) for q, v in zip((5, 25, 50, 75, 95), quantiles,
                                                              strict=True)},
    }


def stability(
    segments_per_extraction, m_sim: float, min_cluster_size: int, labels,
    n_bootstrap: int = 10, random_state=0, neighbours: bool = True,
) -> dict:
    """How much the labelling moves with the threshold and with the sample of extractions.

    Parameters
    ----------
    segments_per_extraction : list of ndarray, shape (n_k, rows, D)
        Represented segments of each extraction, in fit order.
    m_sim, min_cluster_size : as in the fit.
    labels : ndarray, shape (N,)
        The fit's labels of all segments, concatenated.
    neighbours : bool
        Also re-cluster at the neighbouring thresholds (False: the bootstrap only).

    Returns
    -------
    dict
        ``neighbour_ari`` and ``neighbour_clusters`` (keyed ``"x0.5"`` .. ``"x2"``),
        ``bootstrap_ari`` (list), ``bootstrap_ari_mean``, ``bootstrap_ari_std`` (None
        without resamples, and with fewer than two extractions: a resample of one
        extraction is itself).
    """
    everything = np.concatenate(segments_per_extraction)
    out = {"neighbour_ari": {}, "neighbour_clusters": {}}
    for factor in NEIGHBOURS if neighbours else ():
        means, _, other, _ = cluster_segments(everything, m_sim * factor, min_cluster_size)
        out["neighbour_ari"][f"x{factor:g}"] = adjusted_rand_index(labels, other)
        out["neighbour_clusters"][f"x{factor:g}"] = int(len(means))
    rng = np.random.default_rng(random_state)
    n = len(segments_per_extraction)
    scores = []
    # A resample of one extraction is that extraction: its agreement of 1 would say
    # "stable" of a library that has nothing to be stable against.
    for _ in range(n_bootstrap if n > 1 else 0):
        # Sorted indices keep the fit's order rule: extractions in id order.
        pick = np.sort(rng.integers(0, n, n))
        resample = np.concatenate([segments_per_extraction[i] for i in pick])
        means, _, _, _ = cluster_segments(resample, m_sim, min_cluster_size)
        relabelled, _ = assign(everything, means, m_sim)
        scores.append(adjusted_rand_index(labels, relabelled))
    out["bootstrap_ari"] = scores
    # None, not NaN, without resamples: the report must stay valid JSON.
    out["bootstrap_ari_mean"] = float(np.mean(scores)) if scores else None
    out["bootstrap_ari_std"] = float(np.std(scores)) if scores else None
    return out
