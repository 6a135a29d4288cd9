"""A slow, literal implementation of the paper's Algorithm 1, the tests' oracle.

It enumerates every combination of the clusters present for every prime length, as the
paper's loop does, and scores each with a naive Lookup. It shares no code with
``mdssb.mining`` on purpose, so that agreement between the two means something. The rules
(the loop condition, the prime range, the at-least-twice and not-one-label conditions and the
tie order) are the ones ``mdssb.mining`` documents.
"""

from __future__ import annotations

import itertools
import time


class OracleTimeout(Exception):
    """The oracle ran past its deadline."""


def collapse(sequence):
    out = []
    for label in sequence:
        if not out or out[-1] != label:
            out.append(label)
    return out


def count(S, c):
    """Maximum number of non-overlapping occurrences of c, per sequence, greedy from the left."""
    c = list(c)
    p = len(c)
    total = 0
    for s in S:
        i = 0
        while i + p <= len(s):
            if list(s[i : i + p]) == c:
                total += 1
                i += p
            else:
                i += 1
    return total


def lookup(S, c):
    return count(S, c) * len(c)


def delete(S, c):
    c = list(c)
    p = len(c)
    out = []
    for s in S:
        piece = []
        i = 0
        while i < len(s):
            if list(s[i : i + p]) == c:
                if piece:
                    out.append(piece)
                piece = []
                i += p
            else:
                piece.append(s[i])
                i += 1
        if piece:
            out.append(piece)
    return out


def first_occurrence(S, c):
    c = list(c)
    for k, s in enumerate(S):
        for i in range(len(s) - len(c) + 1):
            if list(s[i : i + len(c)]) == c:
                return (k, i)
    return None


def primes_up_to(n):
    return [p for p in range(2, n + 1) if all(p % d for d in range(2, p))]


def mine(S, q=0.5, max_primitives=None, deadline=None, collapse_first=True):
    """Algorithm 1, literally. `deadline` (a time.monotonic value) raises OracleTimeout.

    ``collapse_first=False`` mines the sequences as given, the way later passes mine their
    unit sequences (which may repeat a token).
    """
    S = [collapse(list(s)) if collapse_first else list(s) for s in S]
    size = sum(len(s) for s in S)
    clusters = sorted({label for s in S for label in s})
    primes = primes_up_to(max((len(s) for s in S), default=0) // 2)
    S_star = [s for s in S if s]
    MP = []
    while sum(len(s) for s in S_star) >= q * size and S_star:
        if max_primitives is not None and len(MP) >= max_primitives:
            break
        best, best_key = None, None
        for p in primes:
            for c in itertools.product(clusters, repeat=p):
                if deadline is not None and time.monotonic() > deadline:
                    raise OracleTimeout
                if len(set(c)) == 1:
                    continue
                n = count(S_star, c)
                if n < 2:
                    continue
                key = (-p * n, p, first_occurrence(S_star, c))
                if best_key is None or key < best_key:
                    best, best_key = c, key
        if best is None:
            break
        MP.append(tuple(best))
        S_star = delete(S_star, best)
    return MP


def consolidate(means, counts, m_sim, min_cluster_size=3):
    """The consolidation rule as written: search the whole distance matrix for the
    closest pair (row-major first on ties), merge it, repeat while it is under m_sim."""
    import numpy as np

    from mdssb._segment import pairwise_mse

    means = np.array(means, dtype=np.float64)
    counts = np.array(counts, dtype=np.float64)
    k = len(means)
    owner = np.arange(k)
    if k > 1:
        d = pairwise_mse(means)
        np.fill_diagonal(d, np.inf)
        active = np.ones(k, dtype=bool)
        while True:
            i, j = divmod(int(np.argmin(d)), k)
            if not d[i, j] < m_sim:
                break
            i, j = min(i, j), max(i, j)
            total = counts[i] + counts[j]
            means[i] = (counts[i] * means[i] + counts[j] * means[j]) / total
            counts[i], counts[j] = total, 0
            active[j] = False
            owner[owner == j] = i
            d[j, :] = d[:, j] = np.inf
            row = pairwise_mse(means[i:i + 1], means[active])[0]
            d[i, active] = row
            d[active, i] = row
            d[i, i] = np.inf
    survivors = [c for c in range(k) if owner[c] == c and counts[c] >= min_cluster_size]
    new_index = np.full(k, -1, dtype=np.int64)
    new_index[survivors] = np.arange(len(survivors))
    return means[survivors], counts[survivors].astype(np.int64), new_index[owner]
