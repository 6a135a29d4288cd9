"""Movement-primitive mining: the paper's Algorithm 1 (section II-C) in polynomial time.

A primitive is a recurring sequence of cluster labels. Each extraction's per-segment labels are
collapsed into runs, outlier runs split them into fragments (no primitive spans an outlier),
and primitives are mined greedily: the label sequence of prime length ``p`` that explains the
most data, ``p * (maximum number of non-overlapping occurrences)``, is added to the library and
cut out of the data, until less than a fraction ``q`` of the labels is left unexplained.

The paper scores every combination of clusters of every prime length, which is exponential in
the length. Only sequences that occur can score, so this module counts the ``p``-grams that do
occur instead, and gets the same library (``tests/mdssb/oracle.py`` keeps the literal loop and
the tests compare the two).

Rules the paper leaves open, as implemented here:

* ``|S|`` and ``|S*|`` count labels; the loop runs while ``|S*| >= q * |S|`` and ``S*`` is not
  empty, and stops early when no candidate is left.
* The prime lengths run from 2 to half the longest collapsed sequence of ``S`` (fixed for the
  whole run, not recomputed from ``S*``).
* A candidate must have at least two non-overlapping occurrences in ``S*`` and must not be a
  repetition of a single label.
* Occurrences are counted per sequence, greedily from the left (optimal for a single pattern),
  and the same greedy occurrences are the ones cut out.
* Ties: the higher score wins, then the shorter candidate, then the candidate whose first
  occurrence comes first (sequences in order, then position).

Internally the sequences are packed into one ``int64`` array with a gap value (``-1``) after
each sequence; cutting an occurrence overwrites it with the gap value, so ``S*`` is that array
and its fragments are the runs between gaps.
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ._errors import InputError

__all__ = [
    "OUTLIER",
    "Fragment",
    "Match",
    "Mined",
    "Span",
    "collapse",
    "delete",
    "encode",
    "instance_spans",
    "lookup",
    "mine_passes",
    "mine_primitives",
    "runs",
    "split_sequences",
]

#: Segment label of an outlier (a segment no cluster is close enough to).
OUTLIER = -1

# Marks the end of a packed sequence and every position already cut out. Labels being
# non-negative, no pattern can match across it.
_GAP = -1


@dataclass(frozen=True)
class Fragment:
    """A collapsed stretch of one extraction's labels between outliers.

    Attributes
    ----------
    extraction : int
        Index of the extraction (in the list given to `split_sequences`).
    labels : tuple of int
        The collapsed labels, none of them an outlier, no two neighbours equal.
    spans : tuple of (int, int)
        For each label, the segments ``[start, end)`` of its run in the extraction.

    Examples
    --------
    >>> from mdssb.mining import split_sequences
    >>> fragment = split_sequences([[3, 3, 5, -1, 4]])[0]
    >>> fragment.extraction, fragment.labels, fragment.spans
    (0, (3, 5), ((0, 2), (2, 3)))
    """

    extraction: int
    labels: tuple[int, ...]
    spans: tuple[tuple[int, int], ...]


class Match(NamedTuple):
    """Where a primitive matches a collapsed label sequence: its positions there.

    Attributes
    ----------
    primitive : int
        Index of the primitive in the library.
    sequence : int
        Index of the sequence (or fragment) it occurs in.
    start, end : int
        Positions ``[start, end)`` in the collapsed sequence.

    Examples
    --------
    >>> from mdssb.mining import encode
    >>> instance = encode([[1, 2, 3, 1, 2]], [(1, 2)])[1]
    >>> instance
    Match(primitive=0, sequence=0, start=3, end=5)
    """

    primitive: int
    sequence: int
    start: int
    end: int


class Span(NamedTuple):
    """One occurrence of a primitive in an extraction, in segments (or samples).

    Attributes
    ----------
    primitive : int
        Index of the primitive in the library.
    extraction : int
        Index of the extraction.
    start, end : int
        ``[start, end)`` in segments, or in samples when a segment length was given.

    Examples
    --------
    >>> from mdssb.mining import encode, instance_spans, split_sequences
    >>> fragments = split_sequences([[1, 1, 2, 2, 2]])
    >>> instance_spans(fragments, encode(fragments, [(1, 2)]), l_seg=100)
    [Span(primitive=0, extraction=0, start=0, end=500)]
    """

    primitive: int
    extraction: int
    start: int
    end: int


class Mined(NamedTuple):
    """A primitive library and its instances, as returned by `mine_passes`.

    Attributes
    ----------
    primitives : list of tuple of int
        The primitives, each a tuple of cluster labels.
    instances : list of Match
        Every instance, sorted by primitive, then sequence, then start.

    Examples
    --------
    >>> from mdssb.mining import mine_passes
    >>> mined = mine_passes([[1, 2, 3, 1, 2, 3, 4]])
    >>> mined.primitives, len(mined.instances)
    ([(1, 2, 3)], 2)
    """

    primitives: list[tuple[int, ...]]
    instances: list[Match]


# ---------------------------------------------------------------------------------------------
# Validation


def _labels(values, name: str, minimum: int | None) -> np.ndarray:
    """Check one label sequence and return it as a 1-D ``int64`` array."""
    if isinstance(values, (str, bytes)) or not _is_sequence(values):
        raise InputError(name, f"must be a 1-D sequence of integer labels, got {values!r}")
    try:
        array = np.asarray(values)
    except ValueError as error:  # ragged nesting
        raise InputError(name, "must be a flat 1-D sequence of integer labels") from error
    if array.ndim != 1:
        raise InputError(
            name, f"must be a flat 1-D sequence of integer labels, got shape {array.shape}"
        )
    if array.size == 0:
        return np.zeros(0, dtype=np.int64)
    if array.dtype == object:
        if not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in array):
            raise InputError(name, "must contain integer labels only")
        try:
            array = array.astype(np.int64)
        except OverflowError as error:
            raise InputError(name, "has labels that do not fit in int64") from error
    elif array.dtype.kind not in "iu":
        raise InputError(name, f"must contain integer labels, got dtype {array.dtype}")
    if array.dtype.kind == "u" and array.max() > np.iinfo(np.int64).max:
        raise InputError(name, "has labels that do not fit in int64")
    array = array.astype(np.int64)
    if minimum is not None and array.min() < minimum:
        raise InputError(name, f"must contain labels >= {minimum}, got {int(array.min())}")
    return array


def _is_sequence(values) -> bool:
    return isinstance(values, Sequence) or isinstance(values, np.ndarray) and values.ndim > 0


def _label_lists(items, name: str, minimum: int | None) -> list[np.ndarray]:
    """Check a list of label sequences (or Fragments) and return their labels as arrays."""
    if isinstance(items, (str, bytes)) or not isinstance(items, Iterable):
        raise InputError(name, f"must be a list of label sequences, got {items!r}")
    if isinstance(items, np.ndarray) and items.ndim < 2 and items.dtype != object:
        raise InputError(name, "must be a list of label sequences, not one flat sequence")
    out = []
    for i, item in enumerate(items):
        if isinstance(item, Fragment):
            item = item.labels
        elif not _is_sequence(item):
            raise InputError(
                name, f"must be a list of label sequences; {name}[{i}] is {item!r}"
                " (pass [[...]] for a single sequence)"
            )
        out.append(_labels(item, f"{name}[{i}]", minimum))
    return out


def _sequences(items, name: str) -> list[np.ndarray]:
    return _label_lists(items, name, minimum=0)


def _collapsed(items, name: str) -> list[np.ndarray]:
    """`_sequences`, each collapsed."""
    return [labels[_run_starts(labels)] for labels in _sequences(items, name)]


def _nonempty(pattern: np.ndarray, name: str) -> np.ndarray:
    if pattern.size == 0:
        raise InputError(name, "must not be empty")
    return pattern


def _pattern(c, name: str) -> np.ndarray:
    return _nonempty(_labels(c, name, minimum=0), name)


def _fraction(q) -> float:
    if isinstance(q, bool) or not isinstance(q, numbers.Real) or not 0.0 <= q <= 1.0:
        raise InputError("q", f"must be a number in [0, 1], got {q!r}")
    return float(q)


def _count(value, name: str, minimum: int, optional: bool = False) -> int | None:
    if optional and value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        allowed = "None or an" if optional else "an"
        raise InputError(name, f"must be {allowed} integer >= {minimum}, got {value!r}")
    return int(value)


# ---------------------------------------------------------------------------------------------
# Runs and fragments


def _run_starts(labels: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.r_[labels.size > 0, labels[1:] != labels[:-1]])


def _runs(labels: np.ndarray) -> list[tuple[int, int, int]]:
    starts = _run_starts(labels)
    ends = np.r_[starts[1:], labels.size][: starts.size]
    return list(zip(labels[starts].tolist(), starts.tolist(), ends.tolist(), strict=True))


def runs(labels) -> list[tuple[int, int, int]]:
    """Runs of equal labels in one extraction's per-segment labels.

    Parameters
    ----------
    labels : 1-D sequence of int
        One label per segment, ``-1`` (`OUTLIER`) for an outlier.

    Returns
    -------
    list of (int, int, int)
        ``(label, start_segment, end_segment)`` per run, end exclusive, outlier runs included.

    Examples
    --------
    >>> runs([1, 1, 3, -1, -1, 2])
    [(1, 0, 2), (3, 2, 3), (-1, 3, 5), (2, 5, 6)]
    """
    return _runs(_labels(labels, "labels", minimum=None))


def collapse(labels) -> list[int]:
    """Remove consecutive repeats (the paper's Collapse).

    Parameters
    ----------
    labels : 1-D sequence of int

    Returns
    -------
    list of int

    Examples
    --------
    >>> collapse([1, 1, 3, 1, 2, 2, 4])
    [1, 3, 1, 2, 4]
    """
    return [label for label, _, _ in runs(labels)]


def split_sequences(segment_labels) -> list[Fragment]:
    """Collapse each extraction's segment labels and split them at outliers.

    Parameters
    ----------
    segment_labels : list of 1-D int arrays
        One label per segment for each extraction, ``-1`` for an outlier.

    Returns
    -------
    list of Fragment
        The stretches between outlier runs, in extraction order then time order. Extractions
        with no labelled segment give no fragment.

    Examples
    --------
    >>> split_sequences([[0, 0, 1, -1, 2]])  # doctest: +NORMALIZE_WHITESPACE
    [Fragment(extraction=0, labels=(0, 1), spans=((0, 2), (2, 3))),
     Fragment(extraction=0, labels=(2,), spans=((4, 5),))]
    """
    fragments = []
    for k, labels in enumerate(_label_lists(segment_labels, "segment_labels", minimum=OUTLIER)):
        for labelled, group in itertools.groupby(_runs(labels), key=lambda run: run[0] != OUTLIER):
            if labelled:
                group = list(group)
                fragments.append(
                    Fragment(
                        extraction=k,
                        labels=tuple(label for label, _, _ in group),
                        spans=tuple((start, end) for _, start, end in group),
                    )
                )
    return fragments


# ---------------------------------------------------------------------------------------------
# Packed sequences: the shared machinery of lookup, delete, mining and encoding


def _pack(sequences: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate sequences, each followed by a gap; return the array and the offsets."""
    lengths = np.array([s.size for s in sequences], dtype=np.int64)
    offsets = np.cumsum(lengths + 1) - (lengths + 1)
    stream = np.full(int(lengths.sum()) + len(sequences), _GAP, dtype=np.int64)
    for offset, sequence in zip(offsets, sequences, strict=True):
        stream[offset : offset + sequence.size] = sequence
    return stream, offsets


def _fragments(stream: np.ndarray) -> list[list[int]]:
    """The non-empty runs between gaps, in order."""
    inside = np.r_[False, stream != _GAP, False]
    edges = np.flatnonzero(inside[1:] != inside[:-1])
    return [stream[a:b].tolist() for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _occurrences(stream: np.ndarray, pattern: np.ndarray) -> np.ndarray:
    """Start positions of every occurrence of `pattern`, overlapping ones included."""
    width = pattern.size
    n = stream.size - width + 1
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    match = stream[:n] == pattern[0]
    for j in range(1, width):
        match &= stream[j : j + n] == pattern[j]
    return np.flatnonzero(match)


def _greedy(starts: np.ndarray, width: int) -> np.ndarray:
    """Leftmost non-overlapping subset of sorted occurrence starts of one pattern.

    For occurrences of equal width, taking the leftmost one that fits is optimal, so this is
    also the maximum number of non-overlapping occurrences.
    """
    if starts.size < 2 or np.all(np.diff(starts) >= width):
        return starts
    picked = []
    free = starts[0]
    for start in starts.tolist():
        if start >= free:
            picked.append(start)
            free = start + width
    return np.asarray(picked, dtype=np.int64)


def _cut(stream: np.ndarray, pattern: np.ndarray) -> np.ndarray:
    """Cut the greedy occurrences of `pattern` out of `stream` in place; return their starts."""
    starts = _greedy(_occurrences(stream, pattern), pattern.size)
    stream[(starts[:, None] + np.arange(pattern.size)).ravel()] = _GAP
    return starts


def _instances(
    primitive: int, starts: np.ndarray, width: int, offsets: np.ndarray
) -> list[Match]:
    """Instances from starts in a packed stream whose sequences begin at `offsets`."""
    sequence = np.searchsorted(offsets, starts, side="right") - 1
    local = starts - offsets[sequence]
    return [
        Match(primitive, s, a, a + width)
        for s, a in zip(sequence.tolist(), local.tolist(), strict=True)
    ]


def lookup(S, c) -> int:
    """The paper's Lookup: non-overlapping occurrences of `c` in `S` times its length.

    Parameters
    ----------
    S : list of 1-D sequences of int
        Label sequences (labels >= 0); occurrences never span two sequences.
    c : 1-D sequence of int
        The candidate, non-empty.

    Returns
    -------
    int
        ``len(c)`` times the maximum number of non-overlapping occurrences, counted per
        sequence.

    Examples
    --------
    >>> lookup([[1, 2, 3, 1, 2, 3, 4]], [1, 2])
    4
    """
    pattern = _pattern(c, "c")
    stream, _ = _pack(_sequences(S, "S"))
    return int(_cut(stream, pattern).size * pattern.size)


def delete(S, c) -> list[list[int]]:
    """The paper's Delete: cut every greedy occurrence of `c` out of `S`, splitting it.

    Parameters
    ----------
    S : list of 1-D sequences of int
        Label sequences (labels >= 0).
    c : 1-D sequence of int
        The pattern, non-empty.

    Returns
    -------
    list of list of int
        The pieces left, in order; empty pieces are dropped.

    Examples
    --------
    >>> delete([[1, 2, 3, 1, 2, 3, 4]], [1, 2])
    [[3], [3, 4]]
    """
    pattern = _pattern(c, "c")
    stream, _ = _pack(_sequences(S, "S"))
    _cut(stream, pattern)
    return _fragments(stream)


# ---------------------------------------------------------------------------------------------
# Mining


def _primes(limit: int) -> list[int]:
    sieve = np.ones(max(limit + 1, 2), dtype=bool)
    sieve[:2] = False
    for i in range(2, int(limit**0.5) + 1):
        if sieve[i]:
            sieve[i * i :: i] = False
    return np.flatnonzero(sieve).tolist()


def _dense_rank(keys: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Group equal keys in ``[0, size)``: dense group id per key and the count per group."""
    # Counting beats sorting while the key space is not much larger than the keys.
    if size <= 4 * keys.size + (1 << 16):
        counts = np.bincount(keys, minlength=size)
        present = np.flatnonzero(counts)
        rank = np.zeros(size, dtype=np.int64)
        rank[present] = np.arange(present.size)
        return rank[keys], counts[present]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    return inverse.reshape(-1), counts


def _best_of_length(
    codes: np.ndarray, pos: np.ndarray, ids: np.ndarray, counts: np.ndarray, p: int, floor: int
) -> tuple[int, np.ndarray] | None:
    """The best candidate of length `p` scoring above `floor`, as (score, labels), or None.

    `pos` are the sorted starts of the `p`-grams still in play, `ids` their group (equal
    ``p``-grams share one) and `counts` the raw occurrences per group.
    """
    n_groups = counts.size
    nonoverlapping = counts.copy()
    # Two occurrences of one p-gram overlap only if they are closer than p; only the groups
    # where that happens need the greedy count.
    owner = np.full(codes.size, -1, dtype=np.int64)
    owner[pos] = ids
    periodic = np.zeros(n_groups, dtype=bool)
    for shift in range(1, p):
        periodic[ids[owner[pos + shift] == ids]] = True
    if periodic.any():
        member = periodic[ids]
        sub_ids, sub_pos = ids[member], pos[member]
        order = np.argsort(sub_ids, kind="stable")
        sub_ids, sub_pos = sub_ids[order], sub_pos[order]
        bounds = np.flatnonzero(np.r_[True, sub_ids[1:] != sub_ids[:-1], True])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            nonoverlapping[sub_ids[a]] = _greedy(sub_pos[a:b], p).size
    score = p * nonoverlapping
    candidates = np.flatnonzero((nonoverlapping >= 2) & (score > floor))
    if candidates.size == 0:
        return None
    first = np.full(n_groups, codes.size, dtype=np.int64)
    np.minimum.at(first, ids, pos)
    windows = codes[first[candidates][:, None] + np.arange(p)]
    varied = (windows != windows[:, :1]).any(axis=1)
    candidates, windows = candidates[varied], windows[varied]
    if candidates.size == 0:
        return None
    top = score[candidates] == score[candidates].max()
    winner = int(np.argmin(np.where(top, first[candidates], codes.size)))
    return int(score[candidates[winner]]), windows[winner]


def _best_candidate(codes: np.ndarray, primes: list[int], n_codes: int) -> np.ndarray | None:
    """The winning candidate in `codes` (gap-separated label codes ``0..n_codes-1``).

    The ``k``-grams are grouped one length at a time by extending the ``(k-1)``-gram groups by
    one label. A ``k``-gram's occurrences are occurrences of its prefixes, so groups that occur
    once, or too rarely to beat the best score at the longest prime left, are dropped before
    they are extended.
    """
    if not primes:
        return None
    longest, wanted = primes[-1], set(primes)
    n_gaps = int(np.count_nonzero(codes == _GAP))
    # The shortest prime is 2, so start from the pairs of neighbouring labels.
    pos = np.flatnonzero((codes[:-1] != _GAP) & (codes[1:] != _GAP))
    ids, counts = _dense_rank(codes[pos] * n_codes + codes[pos + 1], n_codes * n_codes)
    n_groups = counts.size
    best_score, best = 0, None
    k = 2
    while True:
        if k in wanted:
            found = _best_of_length(codes, pos, ids, counts, k, best_score)
            if found is not None:
                best_score, best = found
        # No candidate explains more than every label left.
        if k == longest or best_score >= codes.size - n_gaps:
            return best
        occurring = counts[ids]
        alive = (occurring >= 2) & (longest * occurring > best_score)
        pos, ids = pos[alive], ids[alive]
        # A valid k-gram never ends on the last element (each sequence is followed by a gap).
        following = codes[pos + k]
        extends = following != _GAP
        pos = pos[extends]
        if pos.size == 0:
            return best
        ids, counts = _dense_rank(ids[extends] * n_codes + following[extends], n_groups * n_codes)
        n_groups = counts.size
        k += 1


def _mine(stream: np.ndarray, q: float, limit: int | None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Algorithm 1 on a packed stream (not collapsed here); (primitive, cut starts) per pick."""
    valid = stream != _GAP
    alphabet, inverse = np.unique(stream[valid], return_inverse=True)
    codes = np.full(stream.size, _GAP, dtype=np.int64)
    codes[valid] = inverse.reshape(-1)
    gaps = np.flatnonzero(~valid)
    longest = int(np.max(np.diff(np.r_[-1, gaps]) - 1, initial=0))
    primes = _primes(longest // 2)
    total = remaining = int(valid.sum())
    found = []
    while remaining > 0 and remaining >= q * total and (limit is None or len(found) < limit):
        best = _best_candidate(codes, primes, alphabet.size)
        if best is None:
            break
        starts = _cut(codes, best)
        remaining -= starts.size * best.size
        found.append((alphabet[best], starts))
    return found


def mine_primitives(S, q: float = 0.5, max_primitives: int | None = None) -> list[tuple[int, ...]]:
    """Mine movement primitives from label sequences (the paper's Algorithm 1).

    Parameters
    ----------
    S : list of 1-D sequences of int
        Label sequences (labels >= 0). Each is collapsed first (collapsing is idempotent, so
        already collapsed sequences are fine). Sequences are mined separately: pass the
        fragments of `split_sequences` so that no primitive spans an outlier.
    q : float, default 0.5
        Mining continues while at least ``q * |S|`` labels are unexplained; 0 mines until no
        candidate is left, 1 picks at most one primitive.
    max_primitives : int, optional
        Stop after this many primitives.

    Returns
    -------
    list of tuple of int
        The primitives in the order they were found. See the module docstring for the rules.

    Examples
    --------
    >>> mine_primitives([[1, 2, 3, 1, 2, 3, 4]], q=0.5)
    [(1, 2, 3)]
    """
    found = _mine(
        _pack(_collapsed(S, "S"))[0],
        _fraction(q),
        _count(max_primitives, "max_primitives", 0, optional=True),
    )
    return [tuple(primitive.tolist()) for primitive, _ in found]


def encode(sequences, primitives) -> list[Match]:
    """Apply an ordered primitive library the way mining does.

    For each primitive in order, its greedy leftmost non-overlapping occurrences in what is
    left of the sequences are taken and cut out. Encoding the primitives that
    `mine_primitives` found on the same sequences reproduces the mining's cuts.

    Parameters
    ----------
    sequences : list of Fragment or of 1-D sequences of int
        The data, collapsed first (Fragments already are).
    primitives : list of 1-D sequences of int
        The library, in order.

    Returns
    -------
    list of Match
        ``(primitive, sequence, start, end)`` in positions of the collapsed sequences, sorted
        by primitive, then sequence, then start. Use `instance_spans` to get segments.

    Examples
    --------
    >>> [tuple(i) for i in encode([[1, 2, 3, 1, 2, 3, 4]], [(1, 2, 3)])]
    [(0, 0, 0, 3), (0, 0, 3, 6)]
    """
    collapsed = _collapsed(sequences, "sequences")
    patterns = [
        _nonempty(c, f"primitives[{i}]")
        for i, c in enumerate(_label_lists(primitives, "primitives", minimum=0))
    ]
    return _encode(collapsed, patterns)


def _encode(collapsed: list[np.ndarray], patterns: list[np.ndarray]) -> list[Match]:
    stream, offsets = _pack(collapsed)
    instances = []
    for index, pattern in enumerate(patterns):
        instances += _instances(index, _cut(stream, pattern), pattern.size, offsets)
    return instances


def instance_spans(fragments, instances, l_seg: int = 1) -> list[Span]:
    """Map instances on fragments to extraction spans.

    Parameters
    ----------
    fragments : list of Fragment
        The fragments the instances were found on (`split_sequences`).
    instances : list of Match
        From `encode` or `mine_passes`, with ``sequence`` indexing `fragments`.
    l_seg : int, default 1
        Samples per segment; 1 gives spans in segments.

    Returns
    -------
    list of Span
        ``(primitive, extraction, start, end)``: from the first segment of the instance's
        first run to the end of its last run, times `l_seg`.

    Examples
    --------
    Segment labels of one extraction, an outlier in the middle; with ``l_seg=100`` the
    spans are in samples:

    >>> from mdssb.mining import encode, instance_spans, split_sequences
    >>> fragments = split_sequences([[0, 0, 1, -1, 0, 1, 1]])
    >>> spans = instance_spans(fragments, encode(fragments, [(0, 1)]), l_seg=100)
    >>> spans  # doctest: +NORMALIZE_WHITESPACE
    [Span(primitive=0, extraction=0, start=0, end=300),
     Span(primitive=0, extraction=0, start=400, end=700)]
    """
    l_seg = _count(l_seg, "l_seg", 1)
    fragments = list(fragments)
    if not all(isinstance(f, Fragment) for f in fragments):
        raise InputError("fragments", "must be a list of Fragment (from split_sequences)")
    spans = []
    for i, (primitive, sequence, start, end) in enumerate(instances):
        if not 0 <= sequence < len(fragments) or not 0 <= start < end <= len(
            fragments[sequence].labels
        ):
            raise InputError(f"instances[{i}]", "does not lie within the fragments")
        runs_ = fragments[sequence].spans
        spans.append(
            Span(
                primitive,
                fragments[sequence].extraction,
                runs_[start][0] * l_seg,
                runs_[end - 1][1] * l_seg,
            )
        )
    return spans


def mine_passes(
    sequences, q: float = 0.5, n_iter: int = 1, max_primitives: int | None = None
) -> Mined:
    """Mine primitives in several passes, merging primitives that follow each other.

    The first pass is `mine_primitives`. Each further pass rewrites every sequence into units,
    each instance the previous pass cut becoming one token (``n_labels + primitive index``,
    ``n_labels`` being the largest label plus one) and the labels left over staying as they
    are, then mines the unit sequences with the same rules (the same `q`, ``|S|`` counting
    units, prime lengths up to half the longest unit sequence; unit sequences are not
    collapsed, and a repetition of one token is not a candidate). Each primitive found is
    expanded back to its cluster labels; one whose labels are already known reuses that
    entry. Passes stop after `n_iter` or at the first pass that finds nothing new.

    The library lists the latest pass's primitives first (in mining order), then the earlier
    passes' (latest pass first, each in mining order), and keeps only those with an instance
    when the library is applied with `encode`: an earlier primitive stays if it still has an
    occurrence no composite covers. The instances are exactly ``encode(sequences, library)``,
    so training data and new data are cut by the same rule.

    Parameters
    ----------
    sequences : list of Fragment or of 1-D sequences of int
        The data, collapsed first (Fragments already are).
    q : float, default 0.5
        See `mine_primitives`; applies to each pass.
    n_iter : int, default 1
        Number of passes; 1 is the plain Algorithm 1.
    max_primitives : int, optional
        Limit on the primitives found in each pass.

    Returns
    -------
    Mined
        ``primitives`` (tuples of cluster labels) and ``instances`` (positions in the
        collapsed sequences, sorted by primitive, sequence, start). With ``n_iter=1`` the
        primitives are those of `mine_primitives`.

    Examples
    --------
    ``(1, 2)`` and ``(3, 4)`` are mined first; ``3, 4`` always follows ``1, 2``, so the
    second pass merges them, and ``(1, 2)`` stays for its occurrences alone:

    >>> from mdssb.mining import mine_passes
    >>> S = [[1, 2, 3, 4, 10, 1, 2, 11, 1, 2, 3, 4, 12, 1, 2, 13, 1, 2, 3, 4, 14]]
    >>> mine_passes(S, q=0.0, n_iter=1).primitives
    [(1, 2), (3, 4)]
    >>> mine_passes(S, q=0.0, n_iter=2).primitives
    [(1, 2, 3, 4), (1, 2)]
    """
    collapsed = _collapsed(sequences, "sequences")
    q = _fraction(q)
    n_iter = _count(n_iter, "n_iter", 1)
    limit = _count(max_primitives, "max_primitives", 0, optional=True)
    stream, _ = _pack(collapsed)
    n_labels = int(stream.max(initial=_GAP)) + 1
    found_so_far: list[tuple[int, ...]] = []
    born: list[int] = []
    index: dict[tuple[int, ...], int] = {}
    for pass_number in range(n_iter):
        found = _mine(stream, q, limit)
        expanded = [
            tuple(
                label
                for unit in units.tolist()
                for label in ((unit,) if unit < n_labels else found_so_far[unit - n_labels])
            )
            for units, _ in found
        ]
        if all(labels in index for labels in expanded):
            break
        keep = np.ones(stream.size, dtype=bool)
        merged = stream.copy()
        for (units, starts), labels in zip(found, expanded, strict=True):
            if labels not in index:
                index[labels] = len(found_so_far)
                found_so_far.append(labels)
                born.append(pass_number)
            merged[starts] = n_labels + index[labels]
            keep[(starts[:, None] + np.arange(1, units.size)).ravel()] = False
        stream = merged[keep]
    order = sorted(range(len(found_so_far)), key=lambda g: (-born[g], g))
    candidates = [np.asarray(found_so_far[g], dtype=np.int64) for g in order]
    instances = _encode(collapsed, candidates)
    # A primitive that cuts nothing changes no other cut, so dropping it keeps the instances
    # equal to encoding the library that is returned.
    used = sorted({instance.primitive for instance in instances})
    renumber = {g: i for i, g in enumerate(used)}
    return Mined(
        [tuple(candidates[g].tolist()) for g in used],
        [instance._replace(primitive=renumber[instance.primitive]) for instance in instances],
    )
