"""Benchmark primitive mining: the paper's literal loop against the polynomial miner.

Run as ``.venv/bin/python benchmarks/bench_mining.py``. Prints markdown tables to stdout and
writes no files. Part 1 grows the number of clusters K on fixed-size data and times the literal
oracle of ``tests/mdssb/oracle.py`` (which enumerates all K^p label sequences) against
``mine_primitives``, checking that they agree; the oracle gets a time budget per point, so the
script always finishes in about two minutes. Part 2 times the polynomial miner alone at 1x,
10x and 100x the paper's data (110 sequences of about 30 collapsed labels, about 20 clusters).
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

from mdssb.mining import mine_passes, mine_primitives

ORACLE_BUDGET_S = 30.0
CLUSTERS = (2, 3, 4, 5, 6, 7, 8)
SMALL_SEQUENCES, SMALL_LENGTH = 8, 16  # prime lengths 2, 3, 5, 7
PAPER_SEQUENCES, PAPER_CLUSTERS = 110, 20
Q = 0.5


def _load_oracle():
    path = Path(__file__).resolve().parent.parent / "tests" / "oracle.py"
    spec = importlib.util.spec_from_file_location("mining_oracle", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def random_walk(n_sequences, length, k, rng):
    """Collapsed sequences of a walk on a ring of k clusters, steps of +-1 or +-2."""
    steps = np.array([s for s in (-2, -1, 1, 2) if s % k])
    sequences = []
    for _ in range(n_sequences):
        moves = rng.choice(steps, size=length - 1)
        sequences.append((np.r_[rng.integers(k), moves].cumsum() % k).tolist())
    return sequences


def markov_walk(n_sequences, k, rng, sparse=True, lengths=(20, 40)):
    """Sequences from a Markov chain over k clusters, no label followed by itself.

    Sparse: each cluster has three successors (probabilities 0.6, 0.3, 0.1), so motifs recur
    as in recorded motion. Dense: every other cluster equally likely, the hard case for mining
    (many primitives before q is reached).
    """
    successors = [rng.permutation([j for j in range(k) if j != i])[:3] for i in range(k)]
    sequences = []
    for _ in range(n_sequences):
        length = int(rng.integers(lengths[0], lengths[1] + 1))
        s = [int(rng.integers(k))]
        draws = rng.random(length)
        for u in draws[1:]:
            if sparse:
                s.append(int(successors[s[-1]][np.searchsorted([0.6, 0.9], u, side="right")]))
            else:
                x = int(u * (k - 1))
                s.append(x if x < s[-1] else x + 1)
        sequences.append(s)
    return sequences


def timed(fn, repeat=1):
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return result, min(times)


def bench_oracle(oracle):
    print(f"## Literal loop vs polynomial miner (q={Q})\n")
    print(
        f"{SMALL_SEQUENCES} random-walk sequences of {SMALL_LENGTH} collapsed labels; "
        f"oracle budget {ORACLE_BUDGET_S:.0f} s per point.\n"
    )
    print("| K | candidates K^2+K^3+K^5+K^7 | primitives | oracle | mine_primitives | agree |")
    print("|---|---|---|---|---|---|")
    over_budget = False
    for k in CLUSTERS:
        rng = np.random.default_rng(k)
        S = random_walk(SMALL_SEQUENCES, SMALL_LENGTH, k, rng)
        fast, t_fast = timed(lambda S=S: mine_primitives(S, q=Q), repeat=5)
        n_candidates = sum(k**p for p in (2, 3, 5, 7))
        if over_budget:
            oracle_cell, agree = "skipped (> budget)", "-"
        else:
            deadline = time.monotonic() + ORACLE_BUDGET_S
            try:
                slow, t_slow = timed(lambda S=S, d=deadline: oracle.mine(S, q=Q, deadline=d))
            except oracle.OracleTimeout:
                over_budget = True
                oracle_cell, agree = "skipped (> budget)", "-"
            else:
                oracle_cell, agree = f"{t_slow:.3f} s", "yes" if slow == fast else "NO"
        print(
            f"| {k} | {n_candidates:,} | {len(fast)} | {oracle_cell} | "
            f"{t_fast * 1e3:.2f} ms | {agree} |"
        )
    print()


def bench_scale():
    print(f"## Polynomial miner at paper scale and beyond (q={Q})\n")
    print(
        f"Markov sequences of 20-40 collapsed labels over {PAPER_CLUSTERS} clusters "
        "(paper: 110 sequences of about 30 labels).\n"
    )
    print(
        "| scale | transitions | sequences | labels | primitives (1 pass) | mine_primitives "
        "| primitives (n_iter=2) | mine_passes n_iter=2 |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for scale in (1, 10, 100):
        for sparse in (True, False):
            rng = np.random.default_rng(scale)
            S = markov_walk(PAPER_SEQUENCES * scale, PAPER_CLUSTERS, rng, sparse=sparse)
            repeat = 5 if scale == 1 else 3 if scale == 10 else 1
            one, t_one = timed(lambda S=S: mine_primitives(S, q=Q), repeat=repeat)
            two, t_two = timed(lambda S=S: mine_passes(S, q=Q, n_iter=2), repeat=repeat)
            labels = sum(len(s) for s in S)
            print(
                f"| {scale}x | {'sparse' if sparse else 'uniform'} | {len(S):,} | {labels:,} | "
                f"{len(one)} | {t_one:.3f} s | {len(two.primitives)} | {t_two:.3f} s |"
            )
    print()


def main():
    start = time.perf_counter()
    bench_oracle(_load_oracle())
    bench_scale()
    print(f"Total {time.perf_counter() - start:.1f} s (numpy {np.__version__}).")


if __name__ == "__main__":
    main()
