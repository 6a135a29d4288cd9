"""``MDSSB(m_sim="auto")`` on real recorded human motion with per-sample ground truth.

seglearn's smartwatch shoulder-exercise recordings (a pinned dev dependency; the data file
is read directly, since importing seglearn needs pandas). Three subjects' recordings are
concatenated, one stream per subject, so the exercise switches inside a stream; the auto
threshold's segment labels must carry the exercise far beyond chance, for every segment
representation. The full comparison (all subjects, four representations, fixed
thresholds, hmmlearn, TICC, change points) is ``benchmarks/validate_watch.py``; this test
repeats its protocol on a subset, and runs the benchmark's peer wrappers on a tiny input
so that the benchmark cannot rot unnoticed (never on the full data: that is minutes).

Why the floor is 0.05 for "shape": on subjects 1-3 the measured segment ARI is 0.108
(0.083-0.128 over five three-subject subsets, 0.100 on all ten subjects), so 0.05 is half
the measured value. Degenerate thresholds land below it (second test): a threshold at the
1st percentile of the segment energies (77% outliers) gives 0.026, at the 90th (one flat
cluster holds 88% of the segments) 0.003, one cluster or all segments apart 0; a threshold
chosen by the best silhouette times coverage (a flat cluster holds 73-85% of the
segments) gives 0.003-0.040. The permutation bound is about 10 x 0.003.

The other representations' floors are derived the same way, half the segment ARI
measured on subjects 1-3 (``n_bootstrap=0``, 2026-12-17), rounded down:

=============== ============ ============================== ============ =====
representation  subjects 1-3 five three-subject subsets     all ten      floor
=============== ============ ============================== ============ =====
spectrum        0.133        0.075-0.276                    0.147        0.06
shape+level     0.128        0.094-0.135                    0.118        0.06
spectrum+level  0.270        0.092-0.356                    0.081        0.13
=============== ============ ============================== ============ =====

(subsets 1-3, 4-6, 7-9, 8-10 and 2, 5, 9). They vary much more over subsets than
shape's, spectrum+level most: its 0.270 here stands against 0.081 on all ten subjects, so
its floor guards the labels of this subset, not a property of the representation.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from mdssb import MDSSB, adjusted_rand_index, lowpass
from mdssb._represent import REPRESENTATIONS

SUBJECTS = (1, 2, 3)
L_SEG = 50  # 1 s at 50 Hz
CUTOFF = 2.0  # Hz; the repetition rhythm is 0.4-1.2 Hz
FLOOR = 0.05  # "shape", the paper's
FLOORS = {"shape": FLOOR, "spectrum": 0.06, "shape+level": 0.06, "spectrum+level": 0.13}
BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "validate_watch.py"


def _load_watch() -> dict:
    spec = importlib.util.find_spec("seglearn")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("seglearn is not installed: it ships the smartwatch dataset "
                    "(a pinned dev dependency)")
    path = Path(spec.submodule_search_locations[0]) / "data" / "watch_dataset.npy"
    return np.load(path, allow_pickle=True).item()


@pytest.fixture(scope="module")
def watch():
    """Per-subject streams (z-scored over the dataset, low-passed) and segment truth."""
    data = _load_watch()
    x = [np.asarray(r, dtype=np.float64) for r in data["X"]]
    y, subject = np.asarray(data["y"]), np.asarray(data["subject"])
    pooled = np.concatenate(x)
    mean, std = pooled.mean(axis=0), pooled.std(axis=0)
    rng = np.random.default_rng(0)
    features, truth = [], []
    for s in np.unique(subject):  # every subject's order drawn, as in the benchmark
        order = rng.permutation(np.flatnonzero(subject == s))
        if s in SUBJECTS:
            stream = np.concatenate([(x[i] - mean) / std for i in order])
            features.append(lowpass(stream, CUTOFF, fs=50.0))
            t = np.concatenate([np.full(len(x[i]), y[i]) for i in order])
            blocks = t[: len(t) // L_SEG * L_SEG].reshape(-1, L_SEG)
            truth.append([np.bincount(b).argmax() for b in blocks])
    return features, np.concatenate(truth)


def _segment_ari(features, truth, m_sim, representation="shape"):
    model = MDSSB(l_seg=L_SEG, m_sim=m_sim, fs=50.0, n_bootstrap=0,
                  representation=representation).fit(features)
    labels = np.concatenate(model.segment_labels_)
    return model, labels, adjusted_rand_index(labels, truth)


def test_every_representation_has_a_floor():
    assert set(FLOORS) == set(REPRESENTATIONS)


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_auto_threshold_labels_carry_the_exercise(watch, representation):
    features, truth = watch
    model, labels, ari = _segment_ari(features, truth, "auto", representation)
    assert labels.shape == truth.shape
    rng = np.random.default_rng(1)
    null = max(adjusted_rand_index(rng.permutation(labels), truth) for _ in range(20))
    diagnosis = (f"ARI {ari:.3f}, permutation max {null:.4f}, m_sim_ {model.m_sim_:.4g}, "
                 f"{len(model.clusters_)} clusters, outlier share {np.mean(labels < 0):.2f}")
    assert len(model.clusters_) >= 2, diagnosis
    assert np.mean(labels < 0) < 0.5, diagnosis
    assert ari > 10 * max(null, 0.0), diagnosis
    assert ari > FLOORS[representation], diagnosis


def _energy(features):
    """Mean square of every mean-centred segment (its MSE to a flat shape)."""
    segs = np.concatenate([x[: len(x) // L_SEG * L_SEG].reshape(-1, L_SEG, x.shape[1])
                           for x in features])
    return np.mean((segs - segs.mean(axis=1, keepdims=True)) ** 2, axis=(1, 2))


@pytest.mark.parametrize("threshold", [
    lambda e: 1e-3 * np.median(e),  # every segment alone: all outliers
    lambda e: np.percentile(e, 1),  # mostly outliers
    lambda e: np.percentile(e, 90),  # one flat cluster holds ~90% of the segments
    lambda e: 10 * e.max(),  # one cluster
], ids=["all-apart", "mostly-outliers", "flat-sink", "one-cluster"])
def test_degenerate_thresholds_fail_the_same_floor(watch, threshold):
    """The floor has teeth: thresholds that are degenerate on this data fall below it."""
    features, truth = watch
    _, _, ari = _segment_ari(features, truth, float(threshold(_energy(features))))
    assert ari < FLOOR


@pytest.fixture(scope="module")
def benchmark():
    """benchmarks/validate_watch.py as a module (it is a script, not a package)."""
    spec = importlib.util.spec_from_file_location("validate_watch", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _tiny(seed=0, lengths=(400, 350)):
    """Two streams of two alternating 'exercises' (a slow and a fast sway), 6 channels."""
    rng = np.random.default_rng(seed)
    features, truth = [], []
    for n in lengths:
        t = np.arange(n) / 50.0
        label = (np.arange(n) >= n // 2).astype(np.int64)
        freq = np.where(label == 0, 0.5, 1.5)[:, None]
        x = np.sin(2 * np.pi * freq * t[:, None] + np.arange(6)) + 0.1 * rng.normal(size=(n, 6))
        features.append(x + label[:, None])
        truth.append(label)
    return features, truth


def test_peer_wrappers_label_every_sample(benchmark):
    pytest.importorskip("fast_ticc")
    pytest.importorskip("ruptures")
    features, _ = _tiny()
    coarse = [f[::5] for f in features]
    ticc = benchmark.ticc_labels(coarse, n_clusters=2, window=3, iteration_limit=5)
    cpd = benchmark.changepoint_labels(coarse, n_bkps=[1, 1], n_clusters=2, min_size=5)
    for labels in (ticc, cpd):
        assert [len(x) for x in labels] == [len(c) for c in coarse]
        assert all(x.dtype.kind == "i" for x in labels)
        flat = np.concatenate(labels)
        assert set(np.unique(flat)) <= {-1, 0, 1} and (flat >= 0).any()
    # Only TICC leaves samples unlabelled: the ends without a full window.
    assert (np.concatenate(cpd) >= 0).all()
    # TICC's random start is seeded by the wrapper: the benchmark's figures repeat.
    again = benchmark.ticc_labels(coarse, n_clusters=2, window=3, iteration_limit=5)
    assert all((a == b).all() for a, b in zip(ticc, again, strict=True))


def test_peer_fits_score_the_same_samples_as_mdssb(benchmark):
    """The benchmark's fit_* functions run end to end and return comparable scores."""
    pytest.importorskip("hmmlearn")
    pytest.importorskip("fast_ticc")
    pytest.importorskip("ruptures")
    features, truth = _tiny()
    fits = {
        "hmm": benchmark.fit_hmm(features, truth, 2, L_SEG, step=5, n_iter=5),
        "ticc": benchmark.fit_ticc(features, truth, 2, L_SEG, step=10),
        "cpd": benchmark.fit_changepoints(features, truth, [1, 1], 2, L_SEG, step=5),
        "mdssb": benchmark.fit_mdssb(features, truth, L_SEG, "auto", n_bootstrap=0),
    }
    for name, fit in fits.items():
        assert fit["seconds"] >= 0, name
        for key in ("sample_ari", "segment_ari"):
            assert -1.0 <= fit[key] <= 1.0, (name, key, fit[key])
    # Sway frequency and offset tell the two halves apart: the change points find them.
    assert fits["cpd"]["sample_ari"] > 0.5
