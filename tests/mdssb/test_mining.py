"""Tests of mdssb.mining: the paper's examples, edge cases, validation, and the oracle."""

from __future__ import annotations

import numpy as np
import oracle
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mdssb import mining
from mdssb.mining import (
    Fragment,
    Match,
    Span,
    collapse,
    delete,
    encode,
    instance_spans,
    lookup,
    mine_passes,
    mine_primitives,
    runs,
    split_sequences,
)

# ---------------------------------------------------------------------------------------------
# The worked examples of the paper (section II-C)


def test_collapse_paper_example():
    assert collapse([1, 1, 3, 1, 2, 2, 4]) == [1, 3, 1, 2, 4]


def test_lookup_paper_example():
    assert lookup([[1, 2, 3, 1, 2, 3, 4]], [1, 2]) == 4


def test_delete_paper_example():
    assert delete([[1, 2, 3, 1, 2, 3, 4]], [1, 2]) == [[3], [3, 4]]


def test_mine_paper_example():
    assert mine_primitives([[1, 2, 3, 1, 2, 3, 4]], q=0.5) == [(1, 2, 3)]


def test_oracle_agrees_on_paper_examples():
    assert oracle.collapse([1, 1, 3, 1, 2, 2, 4]) == [1, 3, 1, 2, 4]
    assert oracle.lookup([[1, 2, 3, 1, 2, 3, 4]], [1, 2]) == 4
    assert oracle.delete([[1, 2, 3, 1, 2, 3, 4]], [1, 2]) == [[3], [3, 4]]
    assert oracle.mine([[1, 2, 3, 1, 2, 3, 4]], q=0.5) == [(1, 2, 3)]


# ---------------------------------------------------------------------------------------------
# collapse, runs, split_sequences


def test_collapse_edge_cases():
    assert collapse([]) == []
    assert collapse([5]) == [5]
    assert collapse(np.array([2, 2, 2], dtype=np.int32)) == [2]
    assert collapse([-1, -1, 0, -1]) == [-1, 0, -1]
    assert all(type(x) is int for x in collapse(np.array([3, 3, 4])))


def test_runs_include_outliers():
    assert runs([1, 1, 3, -1, -1, 2]) == [(1, 0, 2), (3, 2, 3), (-1, 3, 5), (2, 5, 6)]
    assert runs([]) == []
    assert runs([7]) == [(7, 0, 1)]


def test_split_sequences_splits_at_outlier_runs():
    fragments = split_sequences(
        [np.array([0, 0, 1, -1, -1, 2, 2, 3]), np.array([], dtype=int), [-1, -1], [4, 4, -1]]
    )
    assert fragments == [
        Fragment(extraction=0, labels=(0, 1), spans=((0, 2), (2, 3))),
        Fragment(extraction=0, labels=(2, 3), spans=((5, 7), (7, 8))),
        Fragment(extraction=3, labels=(4,), spans=((0, 2),)),
    ]


def test_split_sequences_no_primitive_spans_an_outlier():
    segments = [[1, 1, 2, -1, 3, 4, 4, 1, 2, -1, -1, 3, 4]]
    fragments = split_sequences(segments)
    assert [f.labels for f in fragments] == [(1, 2), (3, 4, 1, 2), (3, 4)]
    # Joined across the outliers, (1, 2, 3) would win.
    assert mine_primitives([[1, 2, 3, 4, 1, 2, 3, 4]], q=0.0)[0] == (1, 2, 3)
    mined = mine_passes(fragments, q=0.0)
    assert mined.primitives == [(1, 2), (3, 4)]
    outliers = {i for i, label in enumerate(segments[0]) if label == -1}
    for span in instance_spans(fragments, mined.instances):
        assert not outliers & set(range(span.start, span.end))


def test_fragment_is_frozen():
    fragment = Fragment(0, (1,), ((0, 1),))
    with pytest.raises(AttributeError):
        fragment.extraction = 1


# ---------------------------------------------------------------------------------------------
# lookup, delete


def test_lookup_counts_non_overlapping_per_sequence():
    assert lookup([[1, 2, 1, 2, 1]], [1, 2, 1]) == 3  # overlapping occurrences count once
    assert lookup([[1, 2], [1, 2]], [1, 2]) == 4
    assert lookup([[1], [2]], [1, 2]) == 0  # never across sequences
    assert lookup([], [1]) == 0


def test_delete_drops_empty_fragments():
    assert delete([[1, 2], [1, 2, 3], []], [1, 2]) == [[3]]
    assert delete([[1, 2, 1, 2, 1]], [1, 2, 1]) == [[2, 1]]
    assert delete([[3, 4]], [1]) == [[3, 4]]


# ---------------------------------------------------------------------------------------------
# mine_primitives: edge cases and rules


def test_mine_empty_inputs():
    assert mine_primitives([]) == []
    assert mine_primitives([[]]) == []
    assert mine_primitives([[], []], q=0.0) == []


def test_mine_short_sequences_have_no_prime_length():
    # The longest collapsed sequence has 3 labels: 3 // 2 = 1, no prime >= 2.
    assert mine_primitives([[1, 2, 3], [1, 2, 3], [1, 2, 3]], q=0.0) == []
    # Collapsing happens before the prime range is fixed.
    assert mine_primitives([[1, 1, 1, 2, 2, 2, 3, 3]], q=0.0) == []


def test_mine_no_candidate_occurring_twice():
    assert mine_primitives([[1, 2, 3, 4, 5, 6]], q=0.0) == []
    assert mine_primitives([[1, 2, 3], [4, 5, 6, 7]], q=0.0) == []


def test_mine_q_bounds():
    S = [[1, 2, 3, 1, 2, 3, 4, 5, 4, 5, 6, 7, 6, 7]]
    # q = 1: the loop runs once (|S*| = |S|), then |S*| < |S|.
    assert mine_primitives(S, q=1.0) == [(1, 2, 3)]
    # q = 0: mine until no candidate is left.
    assert mine_primitives(S, q=0.0) == [(1, 2, 3), (4, 5), (6, 7)]
    assert mine_primitives(S, q=0.0, max_primitives=2) == [(1, 2, 3), (4, 5)]
    assert mine_primitives(S, q=0.0, max_primitives=0) == []


def test_mine_prime_range_comes_from_S_not_S_star():
    # After (1, 2) is cut, the fragments have 5 labels; the prime 5 stays in range because
    # the range comes from the 12-label sequence.
    S = [[1, 2, 1, 2, 1, 2, 1, 2], [5, 6, 7, 8, 9, 1, 2, 5, 6, 7, 8, 9]]
    assert mine_primitives(S, q=0.0) == oracle.mine(S, q=0.0) == [(1, 2), (5, 6, 7, 8, 9)]


def test_mine_ties_prefer_shorter_then_first():
    # (1, 2) and (3, 4): same score, same length, (3, 4) occurs first.
    S = [[3, 4, 9, 1, 2, 8, 3, 4, 7, 1, 2]]
    assert lookup(S, [1, 2]) == lookup(S, [3, 4]) == 4
    assert mine_primitives(S, q=1.0) == oracle.mine(S, q=1.0) == [(3, 4)]
    # (5, 6) scores 2 * 3 = 6, as does (1, 2, 3) with 3 * 2: the shorter wins.
    S = [[1, 2, 3, 5, 6, 1, 2, 3, 7, 5, 6, 5, 6]]
    assert lookup(S, [5, 6]) == lookup(S, [1, 2, 3]) == 6
    assert mine_primitives(S, q=1.0) == oracle.mine(S, q=1.0) == [(5, 6)]


def test_mine_skips_repetitions_of_one_label():
    # Not collapsed, as in a later pass: 7, 7 occurs twice but is not a primitive.
    found = mining._mine(mining._pack([np.array([7, 7, 1, 7, 7, 2], dtype=np.int64)])[0], 0, None)
    assert found == []
    assert oracle.mine([[7, 7, 1, 7, 7, 2]], q=0.0, collapse_first=False) == []


def test_mine_accepts_large_and_numpy_labels():
    S = [np.array([10**12, 5, 10**12, 5], dtype=np.int64)]
    assert mine_primitives(S, q=0.5) == [(10**12, 5)]
    assert all(type(x) is int for x in mine_primitives(S)[0])


# ---------------------------------------------------------------------------------------------
# encode and instance spans


def test_encode_paper_example():
    instances = encode([[1, 2, 3, 1, 2, 3, 4]], [(1, 2, 3)])
    assert instances == [Match(0, 0, 0, 3), Match(0, 0, 3, 6)]


def test_encode_positions_are_in_collapsed_sequences():
    assert encode([[1, 1, 2, 2, 5, 1, 2]], [(1, 2)]) == [Match(0, 0, 0, 2),
                                                         Match(0, 0, 3, 5)]


def _residue(S, primitives):
    """What is left of the collapsed S after deleting each primitive in turn."""
    left = [collapse(s) for s in S]
    for primitive in primitives:
        left = delete(left, primitive)
    return left


def _uncovered(S, instances):
    """The collapsed S with the instances cut out, as fragments."""
    covered = [np.zeros(len(collapse(s)), dtype=bool) for s in S]
    for _, sequence, start, end in instances:
        assert not covered[sequence][start:end].any()  # instances never overlap
        covered[sequence][start:end] = True
    pieces = []
    for s, mask in zip(S, covered, strict=True):
        labels = collapse(s)
        piece = []
        for label, cut in zip(labels, mask, strict=True):
            if cut:
                if piece:
                    pieces.append(piece)
                piece = []
            else:
                piece.append(label)
        if piece:
            pieces.append(piece)
    return pieces


def test_encode_reproduces_mining_cuts():
    rng = np.random.default_rng(3)
    S = [rng.integers(0, 5, rng.integers(5, 40)).tolist() for _ in range(30)]
    primitives = mine_primitives(S, q=0.2)
    assert len(primitives) >= 3
    instances = encode(S, primitives)
    assert _uncovered(S, instances) == _residue(S, primitives)
    for primitive, sequence, start, end in instances:
        assert tuple(collapse(S[sequence])[start:end]) == primitives[primitive]
    assert mine_passes(S, q=0.2) == (primitives, instances)


def test_instance_spans_map_to_segments_and_samples():
    labels = [np.array([0, 0, 1, 1, 1, -1, 0, 1, 1, 2, 0, 1])]
    fragments = split_sequences(labels)
    mined = mine_passes(fragments, q=0.0)
    assert mined.primitives == [(0, 1)]
    assert mined.instances == [Match(0, 0, 0, 2), Match(0, 1, 0, 2),
                               Match(0, 1, 3, 5)]
    assert instance_spans(fragments, mined.instances) == [
        Span(0, 0, 0, 5),
        Span(0, 0, 6, 9),
        Span(0, 0, 10, 12),
    ]
    assert instance_spans(fragments, mined.instances, l_seg=100)[1] == Span(0, 0, 600, 900)


def test_instance_spans_validation():
    fragments = split_sequences([[0, 1]])
    with pytest.raises(ValueError, match="instances"):
        instance_spans(fragments, [Match(0, 1, 0, 2)])
    with pytest.raises(ValueError, match="fragments"):
        instance_spans([[0, 1]], [Match(0, 0, 0, 2)])
    with pytest.raises(ValueError, match="l_seg"):
        instance_spans(fragments, [], l_seg=0)


# ---------------------------------------------------------------------------------------------
# Further passes (n_iter)

# (1, 2) and (3, 4) both occur on their own too (otherwise the 3-gram (1, 2, 3) would outscore
# (1, 2) in the first pass), but 3, 4 is always preceded by 1, 2. Fillers 10.. occur once.
_PAIRS = [[1, 2, 3, 4, 10, 1, 2, 11, 1, 2, 3, 4, 12, 1, 2, 13, 1, 2, 3, 4, 14]]


def test_first_pass_finds_the_pairs():
    assert mine_primitives(_PAIRS, q=0.0) == [(1, 2), (3, 4)]
    assert mine_passes(_PAIRS, q=0.0, n_iter=1).primitives == [(1, 2), (3, 4)]


def test_second_pass_merges_primitives_that_follow_each_other():
    mined = mine_passes(_PAIRS, q=0.0, n_iter=2)
    # (3, 4) has no instance outside (1, 2, 3, 4) left; (1, 2) still has two.
    assert mined.primitives == [(1, 2, 3, 4), (1, 2)]
    assert mined.instances == [
        Match(0, 0, 0, 4),
        Match(0, 0, 8, 12),
        Match(0, 0, 16, 20),
        Match(1, 0, 5, 7),
        Match(1, 0, 13, 15),
    ]
    # A third pass finds nothing new and changes nothing.
    assert mine_passes(_PAIRS, q=0.0, n_iter=3) == mined


def test_second_pass_keeps_pairs_with_own_instances():
    S = [_PAIRS[0] + [3, 4, 15, 3, 4]]
    mined = mine_passes(S, q=0.0, n_iter=2)
    assert mined.primitives == [(1, 2, 3, 4), (1, 2), (3, 4)]


def test_passes_on_empty_input():
    assert mine_passes([], n_iter=3) == ([], [])
    assert mine_passes([[]], n_iter=2) == ([], [])


# ---------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize("q", [-0.1, 1.5, float("nan"), "0.5", None, True])
def test_q_must_be_a_fraction(q):
    with pytest.raises(ValueError, match="q"):
        mine_primitives([[1, 2, 1, 2]], q=q)
    with pytest.raises(ValueError, match="q"):
        mine_passes([[1, 2, 1, 2]], q=q)


@pytest.mark.parametrize(
    ("S", "where"),
    [
        ([[1.5, 2]], r"S\[0\]"),
        ([[1, 2], [True, False]], r"S\[1\]"),
        ([["a", "b"]], r"S\[0\]"),
        ([[1, [2, 3]]], r"S\[0\]"),
        ([[[1, 2], [3, 4]]], r"S\[0\]"),
        ([[1, -1, 2]], r"S\[0\].*>= 0"),
        ([[2**70]], r"S\[0\]"),
        ([1, 2, 3], "S"),
        (np.array([1, 2, 3]), "S"),
        (5, "S"),
        ("abc", "S"),
    ],
)
def test_sequences_are_validated(S, where):
    with pytest.raises(ValueError, match=where):
        mine_primitives(S)
    with pytest.raises(ValueError, match=where):
        lookup(S, [1, 2])
    with pytest.raises(ValueError, match=where):
        delete(S, [1, 2])


@pytest.mark.parametrize("c", [[], [1.0], [-1, 2], 3, [[1, 2]]])
def test_candidate_is_validated(c):
    with pytest.raises(ValueError, match="c"):
        lookup([[1, 2]], c)
    with pytest.raises(ValueError, match="c"):
        delete([[1, 2]], c)


def test_other_arguments_are_validated():
    with pytest.raises(ValueError, match="max_primitives"):
        mine_primitives([[1, 2]], max_primitives=-1)
    with pytest.raises(ValueError, match="max_primitives"):
        mine_primitives([[1, 2]], max_primitives=1.5)
    with pytest.raises(ValueError, match="n_iter"):
        mine_passes([[1, 2]], n_iter=0)
    with pytest.raises(ValueError, match=r"primitives\[1\]"):
        encode([[1, 2]], [(1, 2), ()])
    with pytest.raises(ValueError, match=r"sequences\[0\]"):
        encode([[0.5]], [(1, 2)])
    with pytest.raises(ValueError, match="labels"):
        collapse([[1, 2]])
    with pytest.raises(ValueError, match="labels"):
        runs(3)
    with pytest.raises(ValueError, match=r"segment_labels\[0\].*>= -1"):
        split_sequences([[0, -2]])
    with pytest.raises(ValueError, match="segment_labels"):
        split_sequences([0, 1, 2])


# ---------------------------------------------------------------------------------------------
# Properties against the oracle and naive versions

labels = st.integers(min_value=0, max_value=3)
sequence = st.lists(labels, min_size=0, max_size=12)
datasets = st.lists(sequence, min_size=1, max_size=4)
fractions = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(min_value=0.0, max_value=1.0))


@settings(max_examples=200, deadline=None)
@given(S=datasets, q=fractions)
def test_mine_matches_the_literal_algorithm(S, q):
    assert mine_primitives(S, q=q) == oracle.mine(S, q=q)


def test_mine_matches_the_literal_algorithm_on_longer_random_data():
    # Hypothesis favours tiny inputs; these always have several prime lengths in range.
    rng = np.random.default_rng(7)
    for _ in range(300):
        S = [rng.integers(0, 4, rng.integers(4, 13)).tolist() for _ in range(rng.integers(1, 5))]
        q = float(rng.choice([0.0, 1.0, rng.random()]))
        assert mine_primitives(S, q=q) == oracle.mine(S, q=q), (S, q)


@settings(max_examples=200, deadline=None)
@given(S=datasets, q=fractions)
def test_later_pass_rules_match_the_literal_algorithm(S, q):
    # Later passes mine sequences that are not collapsed and may repeat a unit.
    stream = mining._pack([np.asarray(s, dtype=np.int64) for s in S])[0]
    found = [tuple(units.tolist()) for units, _ in mining._mine(stream, q, None)]
    assert found == oracle.mine(S, q=q, collapse_first=False)


@settings(max_examples=200, deadline=None)
@given(S=datasets, c=st.lists(labels, min_size=1, max_size=4))
def test_lookup_and_delete_match_naive_versions(S, c):
    assert lookup(S, c) == oracle.lookup(S, c)
    assert delete(S, c) == oracle.delete(S, c)


@settings(max_examples=200, deadline=None)
@given(s=st.lists(st.integers(min_value=-1, max_value=3), max_size=20))
def test_runs_and_collapse_rebuild_the_labels(s):
    assert collapse(s) == oracle.collapse(s) == collapse(collapse(s))
    rebuilt = [label for label, start, end in runs(s) for _ in range(start, end)]
    assert rebuilt == s
    fragments = split_sequences([s])
    assert all(-1 not in f.labels for f in fragments)
    assert sum(len(f.labels) for f in fragments) == sum(1 for x in collapse(s) if x != -1)


@settings(max_examples=200, deadline=None)
@given(S=datasets, q=fractions, n_iter=st.integers(min_value=1, max_value=3))
def test_passes_give_a_consistent_library(S, q, n_iter):
    mined = mine_passes(S, q=q, n_iter=n_iter)
    if n_iter == 1:
        assert mined.primitives == mine_primitives(S, q=q)
    assert mined.instances == encode(S, mined.primitives)
    assert len(set(mined.primitives)) == len(mined.primitives)
    assert {i.primitive for i in mined.instances} == set(range(len(mined.primitives)))
    for primitive, seq, start, end in mined.instances:
        assert tuple(collapse(S[seq])[start:end]) == mined.primitives[primitive]
    _uncovered(S, mined.instances)  # asserts that no two instances overlap
