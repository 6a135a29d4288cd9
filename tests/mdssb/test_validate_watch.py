"""``MDSSB(m_sim="auto")`` on real recorded human motion with per-sample ground truth.

seglearn's smartwatch shoulder-exercise recordings (a pinned dev dependency; the data file
is read directly, since importing seglearn needs pandas). Three subjects' recordings are
concatenated, one stream per subject, so the exercise switches inside a stream; the auto
threshold's segment labels must carry the exercise far beyond chance. The full comparison
(all subjects, fixed thresholds, hmmlearn) is ``benchmarks/validate_watch.py``; this test
repeats its protocol on a subset.

Why the floor is 0.05: on subjects 1-3 the measured segment ARI is 0.108 (0.083-0.128 over
five three-subject subsets, 0.100 on all ten subjects), so 0.05 is half the measured value.
Degenerate thresholds land below it (second test): a threshold at the 1st percentile of the
segment energies (77% outliers) gives 0.026, at the 90th (one flat cluster holds 88% of the
segments) 0.003, one cluster or all segments apart 0; a threshold chosen by the best
silhouette times coverage (a flat cluster holds 73-85% of the segments) gives
0.003-0.040. The permutation bound is about 10 x 0.003.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from mdssb import MDSSB, adjusted_rand_index, lowpass

SUBJECTS = (1, 2, 3)
L_SEG = 50  # 1 s at 50 Hz
CUTOFF = 2.0  # Hz; the repetition rhythm is 0.4-1.2 Hz
FLOOR = 0.05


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


def _segment_ari(features, truth, m_sim):
    model = MDSSB(l_seg=L_SEG, m_sim=m_sim, fs=50.0, n_bootstrap=0).fit(features)
    labels = np.concatenate(model.segment_labels_)
    return model, labels, adjusted_rand_index(labels, truth)


def test_auto_threshold_labels_carry_the_exercise(watch):
    features, truth = watch
    model, labels, ari = _segment_ari(features, truth, "auto")
    assert labels.shape == truth.shape
    rng = np.random.default_rng(1)
    null = max(adjusted_rand_index(rng.permutation(labels), truth) for _ in range(20))
    diagnosis = (f"ARI {ari:.3f}, permutation max {null:.4f}, m_sim_ {model.m_sim_:.4g}, "
                 f"{len(model.clusters_)} clusters, outlier share {np.mean(labels < 0):.2f}")
    assert len(model.clusters_) >= 2, diagnosis
    assert np.mean(labels < 0) < 0.5, diagnosis
    assert ari > 10 * max(null, 0.0), diagnosis
    assert ari > FLOOR, diagnosis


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
