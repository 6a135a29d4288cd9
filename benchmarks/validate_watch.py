"""MDSSB's four representations against segmentation peers on real human motion.

Run as ``.venv/bin/python benchmarks/validate_watch.py [--out PATH]``. Prints a markdown
section for docs/benchmarks.md to stdout (and writes it to PATH with ``--out``; no other
file is written). About one and a half to two and a half minutes on a busy 2-core machine.

Data: seglearn's smartwatch recordings (``seglearn/data/watch_dataset.npy``, read directly
with numpy: importing seglearn needs pandas). 10 subjects each did sets of 20 repetitions
of 7 shoulder exercises with each arm: 140 recordings of a 6-axis wrist IMU (ax, ay, az,
wx, wy, wz) at 50 Hz, one exercise per recording.

Protocol:

* each subject's 14 recordings are concatenated in a seeded shuffled order into one
  continuous stream, so the per-sample truth is the exercise of the recording a sample
  came from and the switches between exercises are what has to be found;
* features: every channel z-scored with its mean and standard deviation over the whole
  dataset, then a zero-phase 4th-order Butterworth low-pass (``mdssb.lowpass``,
  2 Hz by default: the repetition rhythm is 0.4-1.2 Hz, so the fundamental and its
  second harmonic pass). Every method below sees these features;
* ``MDSSB(l_seg=50, m_sim="auto", fs=50, n_bootstrap=10, representation=R)`` on the 10
  streams for each of the four representations R ("shape", the paper's, "spectrum",
  "shape+level", "spectrum+level"), timed with the stability report as a user gets it
  by default, and once more without it (``n_bootstrap=0``, the same labels); "shape"
  also at l_seg 25 and 100. ARI of the segment labels (outliers -1 a class of their
  own) against each segment's majority exercise, and per sample (each sample takes its
  segment's label; the tail shorter than one segment at the end of a stream is left
  out). Chance: the largest ARI of 20 permutations of the labels;
* fixed thresholds at x0.25, x0.5, x2 and x4 the automatic one, to show where "auto"
  lands on the ARI-versus-threshold curve: for "shape" and, if another representation
  scores best, for that one too;
* hmmlearn's ``GaussianHMM(covariance_type="diag", n_iter=50, random_state=0)`` with 7
  states (given the number of exercises) and with as many states as MDSSB ("shape")
  found, fitted on all streams (``lengths=``) and Viterbi-decoded
  (``implementation="scaling"``, hmmlearn's faster equivalent of the log-space
  forward-backward), states repeated back to 50 Hz. To fit the time budget the HMMs see
  the same features decimated: 5x (10 Hz, ``--hmm-step``) for 7 states, 10x (5 Hz,
  ``--hmm-k-step``) for the many-state one, whose cost per sample grows with the square
  of the states; a 7-state fit at that rate is reported too, to show what the coarser
  rate costs. The many-state HMM runs 20 EM iterations (``--hmm-k-iter``), not 50: on
  this data its ARI at 50 was 0.133 against 0.131 at 20, for 2.5x the time. The 7-state
  HMM at 10 Hz is the reference of the speed ratios and of the target;
* TICC (fast-ticc, Toeplitz inverse covariance clustering, per-sample labels with the
  number of clusters given: k=7) on all streams jointly (``ticc_joint_labels``), the
  package's defaults (sparsity 0.11, switching cost 400, up to 1000 iterations) but for
  the window, which spans one segment, 1 s, and a fixed seed (its initial Gaussian
  mixture draws from numpy's global random state: unseeded, three runs gave sample ARI
  0.369-0.393). Decimated 10x (5 Hz, ``--ticc-step``, so the
  window is 5 samples): fast-ticc's default window of 10 samples at 10 Hz took 292 s
  here. The first and last two samples of every stream have no full window and get
  TICC's label -1 (one more class, as MDSSB's outliers); numba compiles TICC on its
  first call, which is timed apart, on a tiny input, and left out of its fit time;
* change points then clustering, the way a change-point segmenter (such as ClaSP) is
  turned into labels: ruptures' binary segmentation (``Binseg(model="l2",
  min_size=1 s)``) on each stream decimated 5x (10 Hz, ``--cpd-step``), given the number
  of change points of each stream (its recordings less one, 13: the truth's count, as
  the HMM is given the number of exercises), then k-means (k=7, ``n_init=3``) on each
  piece's per-channel mean and standard deviation; every sample takes its piece's
  label. claspy itself cannot be installed beside this project's pins (claspy 0.2.8
  requires numpy<2.3, scipy<1.16, scikit-learn<1.8);
* context rows: k-means (k=7, ``n_init=3``) on each segment's channel means (the
  posture, which MDSSB's per-segment mean-centring removes by design) and on each of the
  four representations of the segments as the fitted model compares them
  (``model.represent``).

The target this answers (the issue's): the best representation under ``m_sim="auto"``
reaches at least the 7-state HMM's ARI at 10x its speed or more. The printed reading
computes its statements, and whether the target is met, from the numbers above it.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import logging
import random
import sys
import time
from pathlib import Path

import numpy as np

from mdssb import MDSSB, adjusted_rand_index, lowpass
from mdssb._auto import segment_energy
from mdssb._represent import REPRESENTATIONS

FS = 50.0
SEED = 0
L_SEG = 50
OTHER_L_SEG = (25, 100)
FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
N_PERMUTATIONS = 20
N_EXERCISES = 7
CHANNELS = ("ax", "ay", "az", "wx", "wy", "wz")
TARGET_SPEEDUP = 10.0
DEFAULTS = {"cutoff": 2.0, "seed": SEED, "hmm_step": 5, "hmm_k_step": 10, "hmm_k_iter": 20,
            "ticc_step": 10, "cpd_step": 5}


def dataset_path() -> Path:
    spec = importlib.util.find_spec("seglearn")
    if spec is None or not spec.submodule_search_locations:
        raise SystemExit("seglearn is not installed: `pip install seglearn` (a dev dependency)")
    return Path(spec.submodule_search_locations[0]) / "data" / "watch_dataset.npy"


def load_watch() -> dict:
    """The dataset dict: X (140 arrays (T, 6)), y, y_labels, subject, side, X_labels."""
    return np.load(dataset_path(), allow_pickle=True).item()


def subject_streams(data, cutoff=2.0, seed=SEED, subjects=None):
    """One continuous z-scored (and low-passed) stream per subject, and its per-sample truth.

    Returns
    -------
    features : list of ndarray, shape (T_s, 6)
    truth : list of ndarray of int, shape (T_s,)
        Exercise of the recording each sample came from.
    orders : list of ndarray of int
        Recording indices of each stream, in stream order.
    """
    x = [np.asarray(r, dtype=np.float64) for r in data["X"]]
    y = np.asarray(data["y"])
    subject = np.asarray(data["subject"])
    pooled = np.concatenate(x)
    mean, std = pooled.mean(axis=0), pooled.std(axis=0)
    rng = np.random.default_rng(seed)
    features, truth, orders = [], [], []
    for s in np.unique(subject):  # draw every subject's order, so subsets keep theirs
        order = rng.permutation(np.flatnonzero(subject == s))
        if subjects is not None and s not in subjects:
            continue
        f = np.concatenate([(x[i] - mean) / std for i in order])
        features.append(lowpass(f, cutoff, fs=FS) if cutoff else f)
        truth.append(np.concatenate([np.full(len(x[i]), y[i]) for i in order]))
        orders.append(order)
    return features, truth, orders


def majority(blocks) -> np.ndarray:
    """The most frequent label of every row of ``blocks`` (labels may be -1)."""
    blocks = np.asarray(blocks)
    return np.array([np.bincount(b + 1).argmax() - 1 for b in blocks], dtype=np.int64)


def segment_majority(truth, l_seg: int) -> np.ndarray:
    """Majority truth of every full segment of every stream, concatenated."""
    return np.concatenate([majority(np.asarray(t[: len(t) // l_seg * l_seg]).reshape(-1, l_seg))
                           for t in truth])


def sample_level(segment_labels, l_seg: int) -> np.ndarray:
    """Each segment's label repeated over its samples (tails left out), concatenated."""
    return np.concatenate([np.repeat(np.asarray(s), l_seg) for s in segment_labels])


def covered_truth(truth, l_seg: int) -> np.ndarray:
    return np.concatenate([t[: len(t) // l_seg * l_seg] for t in truth])


def windows(features, l_seg: int) -> np.ndarray:
    """Every full segment of every stream, ``(N, l_seg, D)``, in stream order."""
    return np.concatenate([f[: len(f) // l_seg * l_seg].reshape(-1, l_seg, f.shape[1])
                           for f in features])


def null_bound(labels, truth, n=N_PERMUTATIONS, seed=SEED) -> float:
    """Largest ARI of ``n`` random permutations of ``labels`` against ``truth``."""
    rng = np.random.default_rng(seed)
    return max(adjusted_rand_index(rng.permutation(labels), truth) for _ in range(n))


def coarse_scores(labels, features, truth, step: int, l_seg: int) -> dict:
    """Scores of per-sample labels made on every ``step``-th sample of each stream.

    The labels are repeated back to the full rate and cut to the samples MDSSB labels
    (full segments), so every method is scored on the same samples.
    """
    per_sample = [np.repeat(np.asarray(s), step)[: len(f) // l_seg * l_seg]
                  for s, f in zip(labels, features, strict=True)]
    return {
        "sample_ari": adjusted_rand_index(np.concatenate(per_sample),
                                          covered_truth(truth, l_seg)),
        "segment_ari": adjusted_rand_index(
            np.concatenate([majority(s.reshape(-1, l_seg)) for s in per_sample]),
            segment_majority(truth, l_seg)),
        "used": int(len(np.unique(np.concatenate(per_sample)))),
        "unlabelled": float(np.mean(np.concatenate(per_sample) < 0)),
    }


def fit_mdssb(features, truth, l_seg, m_sim, n_bootstrap=10, representation="shape") -> dict:
    t0 = time.perf_counter()
    model = MDSSB(l_seg=l_seg, m_sim=m_sim, fs=FS, n_bootstrap=n_bootstrap,
                  representation=representation).fit(features, channels=CHANNELS)
    seconds = time.perf_counter() - t0
    labels = np.concatenate(model.segment_labels_)
    seg_truth = segment_majority(truth, l_seg)
    kept = labels[labels >= 0]
    # What the clustering compared, and where m_sim="auto" measures energy from.
    represented = model.represent(windows(features, l_seg))
    # Where m_sim="auto" measured the energies from (docs/algorithm.md).
    centre = represented.mean(axis=0) if representation.startswith("spectrum") else None
    energy = segment_energy(represented, centre)
    biggest = int(np.bincount(kept).argmax()) if kept.size else None
    return {
        "model": model,
        "representation": representation,
        "represented": represented,
        "seconds": seconds,
        "m_sim": model.m_sim_,
        "clusters": len(model.clusters_),
        "outliers": float(np.mean(labels < 0)),
        "largest": float(np.bincount(kept).max() / len(labels)) if kept.size else 0.0,
        "quiet": float(np.mean(energy < model.m_sim_)),  # segments within m_sim of centre
        # Energy of the largest cluster's mean (about the same centre), as a share of m_sim.
        "largest_energy": (float(segment_energy(model.clusters_[biggest], centre))
                           / model.m_sim_ if biggest is not None else float("nan")),
        "segment_ari": adjusted_rand_index(labels, seg_truth),
        "sample_ari": adjusted_rand_index(sample_level(model.segment_labels_, l_seg),
                                          covered_truth(truth, l_seg)),
        "null": null_bound(labels, seg_truth),
        "labels": labels,
    }


def fit_hmm(features, truth, n_states, l_seg, step, n_iter=50) -> dict:
    from hmmlearn.hmm import GaussianHMM

    logging.getLogger("hmmlearn").setLevel(logging.ERROR)  # "not converging" chatter
    coarse = [f[::step] for f in features]
    lengths = [len(f) for f in coarse]
    t0 = time.perf_counter()
    # "scaling" is hmmlearn's other (equivalent, faster) forward-backward.
    hmm = GaussianHMM(n_components=n_states, covariance_type="diag", n_iter=n_iter,
                      random_state=0, implementation="scaling")
    hmm.fit(np.concatenate(coarse), lengths=lengths)
    states = np.split(hmm.predict(np.concatenate(coarse), lengths=lengths),
                      np.cumsum(lengths)[:-1])
    seconds = time.perf_counter() - t0
    history = list(hmm.monitor_.history)
    return {
        "seconds": seconds,
        "iterations": int(hmm.monitor_.iter),
        # Last log-likelihood gain, relative to the log-likelihood.
        "gain": (float((history[-1] - history[-2]) / abs(history[-1]))
                 if len(history) > 1 else float("nan")),
        "tol_reached": len(history) > 1 and history[-1] - history[-2] < hmm.tol,
        **coarse_scores(states, features, truth, step, l_seg),
    }


class _TiccLog(logging.Handler):
    """Counts fast-ticc's iterations and notes whether its labels converged."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.iterations, self.converged = 0, False

    def emit(self, record):
        message = record.getMessage()
        self.iterations += message.startswith("TICC: Beginning iteration")
        self.converged |= "converged" in message


def ticc_labels(streams, n_clusters: int, window: int, log: _TiccLog | None = None,
                seed: int = SEED, **options) -> list[np.ndarray]:
    """fast-ticc's joint per-sample labels of several streams (-1 where no full window).

    Parameters
    ----------
    streams : list of ndarray, shape (T_s, D)
    n_clusters, window : int
        TICC's ``num_clusters`` and ``window_size`` (samples).
    log : _TiccLog, optional
        Receives the iteration count.
    seed : int
        fast-ticc draws its initial labels (a Gaussian mixture) from numpy's global
        random state and refills empty clusters from Python's; both are seeded with
        ``seed`` for the call and restored after it, so a run is reproducible.
    **options
        More keyword arguments of ``fast_ticc.ticc_joint_labels`` (its defaults else).

    Returns
    -------
    list of ndarray of int, shape (T_s,)
    """
    import fast_ticc

    logger = logging.getLogger("fast_ticc")
    level, propagate = logger.level, logger.propagate
    if log is not None:  # its INFO lines go to ``log`` only
        logger.addHandler(log)
        logger.setLevel(logging.INFO)
        logger.propagate = False
    np_state, py_state = np.random.get_state(), random.getstate()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002  (fast-ticc reads the legacy global state)
    random.seed(seed)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # it prints its arguments
            result = fast_ticc.ticc_joint_labels(
                [np.ascontiguousarray(s, dtype=np.float64) for s in streams],
                window_size=window, num_clusters=n_clusters, **options)
    finally:
        np.random.set_state(np_state)  # noqa: NPY002
        random.setstate(py_state)
        if log is not None:
            logger.removeHandler(log)
            logger.setLevel(level)
            logger.propagate = propagate
    return [np.asarray(p, dtype=np.int64) for p in result.point_labels]


def changepoint_labels(streams, n_bkps, n_clusters: int, min_size: int,
                       random_state: int = 0) -> list[np.ndarray]:
    """ruptures' binary segmentation of each stream, then k-means over all its pieces.

    Parameters
    ----------
    streams : list of ndarray, shape (T_s, D)
    n_bkps : int or sequence of int
        Change points of each stream (one number for all, or one per stream).
    n_clusters : int
        k of the k-means over the pieces' per-channel means and standard deviations.
    min_size : int
        Shortest piece, samples.

    Returns
    -------
    list of ndarray of int, shape (T_s,)
        Every sample's piece's cluster.
    """
    import ruptures
    from sklearn.cluster import KMeans

    counts = np.broadcast_to(np.asarray(n_bkps), (len(streams),))
    pieces, bounds = [], []
    for s, n in zip(streams, counts, strict=True):
        s = np.asarray(s, dtype=np.float64)
        ends = ruptures.Binseg(model="l2", min_size=min_size).fit(s).predict(n_bkps=int(n))
        edges = [0, *ends]
        bounds.append(edges)
        pieces.extend(np.concatenate([s[a:b].mean(axis=0), s[a:b].std(axis=0)])
                      for a, b in zip(edges[:-1], edges[1:], strict=True))
    k = min(n_clusters, len(pieces))
    piece_labels = iter(KMeans(k, n_init=3, random_state=random_state)
                        .fit_predict(np.asarray(pieces)))
    out = []
    for s, edges in zip(streams, bounds, strict=True):
        labels = np.empty(len(s), dtype=np.int64)
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            labels[a:b] = next(piece_labels)
        out.append(labels)
    return out


def fit_ticc(features, truth, n_clusters, l_seg, step) -> dict:
    coarse = [f[::step] for f in features]
    window = max(2, l_seg // step)
    # numba compiles TICC's kernels on the first call: once per process, timed apart.
    rng = np.random.default_rng(0)
    d = features[0].shape[1]
    t0 = time.perf_counter()
    ticc_labels([rng.normal(size=(60, d)), rng.normal(size=(50, d))], 2, window,
                iteration_limit=3)
    compile_s = time.perf_counter() - t0
    log = _TiccLog()
    t0 = time.perf_counter()
    labels = ticc_labels(coarse, n_clusters, window, log=log)
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "compile_s": compile_s, "window": window,
            "iterations": log.iterations, "converged": log.converged,
            **coarse_scores(labels, features, truth, step, l_seg)}


def fit_changepoints(features, truth, n_bkps, n_clusters, l_seg, step) -> dict:
    coarse = [f[::step] for f in features]
    t0 = time.perf_counter()
    labels = changepoint_labels(coarse, n_bkps, n_clusters, min_size=max(2, l_seg // step))
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "pieces": int(sum(np.asarray(n_bkps) + 1)),
            **coarse_scores(labels, features, truth, step, l_seg)}


def kmeans_context(features, truth, l_seg, fits) -> dict:
    """Segment ARI of k-means (k=7) on the posture and on each fitted representation."""
    from sklearn.cluster import KMeans

    seg_truth = segment_majority(truth, l_seg)
    inputs = {"posture": windows(features, l_seg).mean(axis=1)}
    inputs.update({rep: r["represented"].reshape(len(r["represented"]), -1)
                   for rep, r in fits.items()})
    return {name: adjusted_rand_index(
                KMeans(N_EXERCISES, n_init=3, random_state=0).fit_predict(x), seg_truth)
            for name, x in inputs.items()}


def fmt(x, digits=3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def stability_cells(model) -> tuple[str, str]:
    st = getattr(model, "stability_", None)
    if not st:
        return "n/a", "n/a"
    neighbours = ", ".join(f"{k} {v:.2f}" for k, v in st.get("neighbour_ari", {}).items())
    boot = f"{st['bootstrap_ari_mean']:.2f} ± {st['bootstrap_ari_std']:.2f}"
    return neighbours or "n/a", boot


def threshold_curve(features, truth, base) -> list[tuple[float, dict]]:
    """``base`` (an auto fit at L_SEG) and fixed thresholds at FACTORS times its m_sim.

    ``base`` is the fit without the stability report, so that every time is a fit's.
    """
    return [(factor, base if factor == 1.0 else fit_mdssb(
                features, truth, L_SEG, base["m_sim"] * factor, n_bootstrap=0,
                representation=base["representation"]))
            for factor in FACTORS]


def command(args) -> str:
    cmd = "`.venv/bin/python benchmarks/validate_watch.py"
    for name, default in DEFAULTS.items():
        value = getattr(args, name)
        if value != default:
            cmd += f" --{name.replace('_', '-')} {value:g}"
    return cmd + "`"


def report(args) -> str:
    t_start = time.perf_counter()
    data = load_watch()
    features, truth, orders = subject_streams(data, args.cutoff, args.seed)
    n_samples = sum(len(f) for f in features)
    lines = []
    add = lines.append
    add("## Real motion: smartwatch shoulder exercises (seglearn)\n")
    add(f"Command: {command(args)}\n")
    add(
        f"Data: seglearn's `watch_dataset.npy`, {len(data['X'])} recordings of a 6-axis wrist "
        f"IMU at 50 Hz, {len(np.unique(data['subject']))} subjects x "
        f"{len(data['y_labels'])} exercises ({', '.join(data['y_labels'])}) x 2 arms, one "
        "exercise per recording. Each subject's 14 recordings are concatenated in a seeded "
        f"shuffled order (seed {args.seed}) into one stream ({n_samples} samples in all), so "
        "the per-sample truth is the exercise of the recording a sample came from. Features: "
        "the 6 channels z-scored over the whole dataset, then a zero-phase 4th-order "
        f"Butterworth low-pass at {args.cutoff:g} Hz (the repetition rhythm is 0.4-1.2 Hz); "
        "every method sees them. ARI is against the exercise (7 classes); outliers and "
        "unlabelled samples (-1) count as one more class; 'segment' compares each "
        f"{L_SEG}-sample segment's label (for per-sample methods: its majority label) with "
        "its majority exercise, 'sample' gives every sample its segment's label (stream "
        "tails shorter than a segment left out, for every method). Chance is the largest "
        f"ARI of {N_PERMUTATIONS} permutations of the labels. The protocol in full is the "
        "script's docstring.\n"
    )

    # MDSSB auto: every representation at L_SEG, "shape" at the other lengths too.
    reps = {rep: fit_mdssb(features, truth, L_SEG, "auto", n_bootstrap=10, representation=rep)
            for rep in REPRESENTATIONS}
    bare = {rep: fit_mdssb(features, truth, L_SEG, "auto", n_bootstrap=0, representation=rep)
            for rep in REPRESENTATIONS}
    lengths = {L_SEG: reps["shape"]}
    lengths.update({l_seg: fit_mdssb(features, truth, l_seg, "auto", n_bootstrap=10)
                    for l_seg in OTHER_L_SEG})
    base = reps["shape"]
    add('### MDSSB, `m_sim="auto"`: four representations, three segment lengths\n')
    add("| representation | l_seg | m_sim_ | clusters | outlier share | largest cluster share "
        "| segment ARI | sample ARI | chance (max of 20) | neighbour-threshold ARI "
        "| bootstrap ARI (mean ± sd, 10) | fit s | fit s without the report |")
    add("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = [(rep, L_SEG, r, bare[rep]) for rep, r in reps.items()]
    rows[1:1] = [("shape", l_seg, lengths[l_seg], None) for l_seg in OTHER_L_SEG]
    for rep, l_seg, r, b in rows:
        neighbours, boot = stability_cells(r["model"])
        add(f"| {rep} | {l_seg} ({l_seg / FS:g} s) | {r['m_sim']:.4g} | {r['clusters']} "
            f"| {r['outliers']:.2f} | {r['largest']:.2f} | {r['segment_ari']:.3f} "
            f"| {r['sample_ari']:.3f} | {r['null']:.4f} | {neighbours} | {boot} "
            f"| {r['seconds']:.1f} | {fmt(b and b['seconds'], 2)} |")
    add("")

    # Threshold curves around the automatic choice.
    best_rep = max(reps, key=lambda k: reps[k]["segment_ari"])
    curves = {rep: threshold_curve(features, truth, bare[rep])
              for rep in dict.fromkeys(("shape", best_rep))}
    add(f"### Where auto lands: fixed thresholds around it (l_seg={L_SEG})\n")
    add("Fit seconds without the stability report (it is made for `\"auto\"` only).\n")
    add("| representation | m_sim | x auto | clusters | outlier share | largest cluster share "
        "| segment ARI | sample ARI | fit s |")
    add("|---|---|---|---|---|---|---|---|---|")
    curve_best = {}
    for rep, curve in curves.items():
        best_factor, best = max(curve, key=lambda fr: fr[1]["segment_ari"])
        curve_best[rep] = best_factor, best
        for factor, r in curve:
            tag = " (auto)" if factor == 1.0 else ""
            tag += " (best)" if factor == best_factor else ""
            add(f"| {rep} | {r['m_sim']:.4g} | x{factor:g}{tag} | {r['clusters']} "
                f"| {r['outliers']:.2f} | {r['largest']:.2f} | {r['segment_ari']:.3f} "
                f"| {r['sample_ari']:.3f} | {r['seconds']:.1f} |")
    add("")

    # Peers.
    hmm7 = fit_hmm(features, truth, N_EXERCISES, L_SEG, args.hmm_step)
    hmm7_coarse = (fit_hmm(features, truth, N_EXERCISES, L_SEG, args.hmm_k_step)
                   if args.hmm_k_step != args.hmm_step else None)
    hmm_k = fit_hmm(features, truth, base["clusters"], L_SEG, args.hmm_k_step,
                    args.hmm_k_iter)
    ticc = fit_ticc(features, truth, N_EXERCISES, L_SEG, args.ticc_step)
    n_bkps = [len(o) - 1 for o in orders]
    cpd = fit_changepoints(features, truth, n_bkps, N_EXERCISES, L_SEG, args.cpd_step)
    km = kmeans_context(features, truth, L_SEG, reps)
    ref_s = hmm7["seconds"]

    def speed(seconds):
        return f"{ref_s / seconds:.2f}"

    add(f"### Side by side on the same features (segments of {L_SEG} samples)\n")
    add(f"Speed vs HMM: the fit seconds of the 7-state HMM at {FS / args.hmm_step:g} Hz "
        "divided by the method's (above 1: faster than that HMM).\n")
    add("| method | states / clusters | sample ARI | segment ARI | fit s | speed vs HMM |")
    add("|---|---|---|---|---|---|")
    for rep, r in reps.items():
        add(f'| MDSSB `m_sim="auto"`, {rep} (incl. the stability report) | {r["clusters"]} '
            f'| {r["sample_ari"]:.3f} | {r["segment_ari"]:.3f} | {r["seconds"]:.1f} '
            f'| {speed(r["seconds"])} |')
    for rep, r in bare.items():
        add(f'| MDSSB `m_sim="auto"`, {rep}, without the stability report | {r["clusters"]} '
            f'| {r["sample_ari"]:.3f} | {r["segment_ari"]:.3f} | {r["seconds"]:.2f} '
            f'| {speed(r["seconds"])} |')
    for rep, (factor, r) in curve_best.items():
        add(f"| MDSSB, {rep}, best fixed threshold above (oracle, x{factor:g}) "
            f"| {r['clusters']} | {r['sample_ari']:.3f} | {r['segment_ari']:.3f} "
            f"| {r['seconds']:.2f} | {speed(r['seconds'])} |")
    hmms = [(f"{N_EXERCISES}", hmm7, N_EXERCISES, args.hmm_step)]
    if hmm7_coarse is not None:
        hmms.append((f"{N_EXERCISES}", hmm7_coarse, N_EXERCISES, args.hmm_k_step))
    hmms.append((f"{base['clusters']} (as many as MDSSB's shape clusters)", hmm_k,
                 base["clusters"], args.hmm_k_step))
    for name, h, n, step in hmms:
        stop = ("converged" if h["tol_reached"] else
                f"{h['iterations']} iterations, last gain {h['gain']:.1e} of log L")
        add(f"| GaussianHMM, {name} states, diag, at {FS / step:g} Hz ({stop}) "
            f"| {n} ({h['used']} used) | {h['sample_ari']:.3f} | {h['segment_ari']:.3f} "
            f"| {h['seconds']:.1f} | {speed(h['seconds'])} |")
    ticc_stop = (f"converged in {ticc['iterations']} iterations" if ticc["converged"]
                 else f"stopped after {ticc['iterations']} iterations")
    add(f"| TICC (fast-ticc), k={N_EXERCISES}, window {ticc['window']} samples (1 s) at "
        f"{FS / args.ticc_step:g} Hz ({ticc_stop}; {ticc['unlabelled']:.1%} unlabelled) "
        f"| {N_EXERCISES} ({ticc['used'] - (ticc['unlabelled'] > 0)} used) "
        f"| {ticc['sample_ari']:.3f} | {ticc['segment_ari']:.3f} | {ticc['seconds']:.1f} "
        f"| {speed(ticc['seconds'])} |")
    given = (f"{n_bkps[0]}" if min(n_bkps) == max(n_bkps) else f"{min(n_bkps)}-{max(n_bkps)}")
    add(f"| change points (ruptures Binseg, l2, {given} per stream given) "
        f"at {FS / args.cpd_step:g} Hz, then k-means (k={N_EXERCISES}) on the "
        f"{cpd['pieces']} pieces' means and sds | {N_EXERCISES} ({cpd['used']} used) "
        f"| {cpd['sample_ari']:.3f} | {cpd['segment_ari']:.3f} | {cpd['seconds']:.1f} "
        f"| {speed(cpd['seconds'])} |")
    add(f"| context: k-means (k={N_EXERCISES}) on each segment's channel means (posture) "
        f"| {N_EXERCISES} | - | {km['posture']:.3f} | - | - |")
    for rep in reps:
        add(f"| context: k-means (k={N_EXERCISES}) on the segments' {rep} representation "
            f"(`model.represent`) | {N_EXERCISES} | - | {km[rep]:.3f} | - | - |")
    add("")
    add("The HMMs, TICC and the change-point segmenter see the features decimated to fit "
        "the time budget (the low-passed signal has little above 5 Hz) and their labels are "
        "repeated back to 50 Hz; their sample ARI covers the same samples as MDSSB's "
        f"(stream tails shorter than a segment left out). The {base['clusters']}-state HMM "
        f"runs {args.hmm_k_iter} EM iterations (its ARI barely moves from 20 to 50); "
        "`--hmm-step 1 --hmm-k-step 1 --hmm-k-iter 50` fits both at 50 Hz with 50 "
        f"iterations, many times slower. numba's compilation of TICC ({ticc['compile_s']:.1f}"
        " s, once per process) is not in its fit time. The change-point segmenter is given "
        "the true number of switches of each stream: more than any other method is told.\n")

    # Interpretation, from the numbers above.
    best_factor, best = curve_best["shape"]
    curve = curves["shape"]
    worse = [f"x{f:g}" for f, r in curve if f != 1.0 and r["segment_ari"] < base["segment_ari"]]
    if best_factor == 1.0:
        lands = "is the best of the fixed thresholds tried"
    else:
        lands = (f"is {best['segment_ari'] - base['segment_ari']:.3f} ARI below the best "
                 f"fixed threshold tried (x{best_factor:g})")
    by_length = max(lengths, key=lambda k: lengths[k]["segment_ari"])
    st = base["model"].stability_ or {}
    neighbour = st.get("neighbour_ari", {})
    double = dict(curve).get(2.0)
    add("**Reading.**\n")
    top = reps[best_rep]
    gap_s = top["sample_ari"] - hmm7["sample_ari"]
    gap_g = top["segment_ari"] - hmm7["segment_ari"]
    speedup, speedup_bare = ref_s / top["seconds"], ref_s / bare[best_rep]["seconds"]
    ari_met, speed_met = gap_s >= 0 and gap_g >= 0, speedup >= TARGET_SPEEDUP
    met = ari_met and speed_met
    add(f"- **Target {'met' if met else 'not met'}** (the best representation under "
        f"`m_sim=\"auto\"` reaches at least the 7-state HMM's ARI at {TARGET_SPEEDUP:g}x its "
        f"speed or more). The best representation here is {best_rep} (segment ARI "
        f"{top['segment_ari']:.3f}, sample ARI {top['sample_ari']:.3f}); the HMM at "
        f"{FS / args.hmm_step:g} Hz reaches {hmm7['segment_ari']:.3f} and "
        f"{hmm7['sample_ari']:.3f}. ARI: "
        + ("met" if ari_met else
           f"not met, {top['sample_ari'] / hmm7['sample_ari']:.0%} of the HMM's sample ARI")
        + f". Speed: {speedup:.2f}x the HMM's with the stability report ("
        + ("met" if speed_met else "not met")
        + f"), {speedup_bare:.1f}x without it"
        + (" (which would meet the speed half on its own)"
           if speedup_bare >= TARGET_SPEEDUP and not speed_met else "") + ". "
        + ("Even the best fixed threshold tried (an oracle) stays below the HMM: "
           if all(r["sample_ari"] < hmm7["sample_ari"] for _, r in curve_best.values())
           else "The best fixed threshold tried (an oracle): ")
        + ", ".join(f"{rep} x{f:g} {r['sample_ari']:.3f}" for rep, (f, r) in curve_best.items())
        + ".")
    above = [rep for rep, r in reps.items() if r["segment_ari"] > 10 * max(r["null"], 1e-3)]
    vs_shape = ", ".join(f"{rep} {r['segment_ari']:.3f}" for rep, r in reps.items()
                         if rep != "shape")
    level_effect = []
    for plain in ("shape", "spectrum"):
        d = reps[plain + "+level"]["segment_ari"] - reps[plain]["segment_ari"]
        level_effect.append(f"{'raises' if d > 0 else 'lowers'} {plain}'s by {abs(d):.3f}")
    add(f"- Representations: against shape's segment ARI {base['segment_ari']:.3f}, "
        f"{vs_shape}. "
        + ("All four carry the exercise far above chance (over ten times the permutation "
           "maximum)" if len(above) == len(reps) else
           f"Only {', '.join(above) or 'none'} carry the exercise over ten times the "
           "permutation maximum")
        + f". Appending the level row {level_effect[0]} and {level_effect[1]}. k-means "
        f"(k=7) on the same representations: "
        + ", ".join(f"{rep} {km[rep]:.3f}" for rep in reps)
        + f"; on the posture alone {km['posture']:.3f}"
        + (". k-means given k=7 beats MDSSB's own labels on every representation: the "
           "representations carry more of the exercise than MDSSB's many clusters (phases "
           "of repetitions, below) show" if all(km[r] > reps[r]["segment_ari"] for r in reps)
           else "") + ".")
    peers = {f"the {N_EXERCISES}-state HMM": hmm7, "TICC": ticc, "change points + k-means": cpd,
             f"MDSSB ({best_rep})": top}
    ranked = sorted(peers, key=lambda k: -peers[k]["sample_ari"])
    add("- By sample ARI: " + ", ".join(f"{k} {peers[k]['sample_ari']:.3f}" for k in ranked)
        + f". Fit seconds: TICC {ticc['seconds']:.1f} ({ticc['seconds'] / ref_s:.1f}x the "
        f"HMM's), change points + k-means {cpd['seconds']:.1f}, the HMM {ref_s:.1f}, MDSSB "
        f"({best_rep}) {top['seconds']:.1f} with its stability report and "
        f"{bare[best_rep]['seconds']:.2f} without.")
    verdict = ("a sensible one" if base["segment_ari"] >= 0.8 * best["segment_ari"]
               else "not the best one")
    add(f"- For shape (the paper's), the automatic threshold is {verdict} on this data: the "
        f"labels carry the exercise far above chance (segment ARI {base['segment_ari']:.3f} "
        f"against a permutation maximum of {base['null']:.4f}), and auto {lands}"
        + (f"; {', '.join(worse)} do worse" if worse else "")
        + f". Of the three segment lengths, {by_length} samples scores best "
        f"({lengths[by_length]['segment_ari']:.3f}).")
    if best_rep != "shape":
        bf, b = curve_best[best_rep]
        add(f"- For {best_rep}, auto "
            + ("is the best of the fixed thresholds tried" if bf == 1.0 else
               f"is {b['segment_ari'] - top['segment_ari']:.3f} ARI below the best fixed "
               f"threshold tried (x{bf:g}, {b['segment_ari']:.3f})") + ".")
    shaky = min(neighbour.get("x0.8", 0.0), neighbour.get("x1.25", 0.0),
                st.get("bootstrap_ari_mean", 0.0)) < 0.8
    add(f"- Shape's labels are {'only moderately' if shaky else 'fairly'} stable: "
        "those at x0.8 and x1.25 the threshold agree with the chosen ones at ARI "
        f"{neighbour.get('x0.8', float('nan')):.2f}"
        f" and {neighbour.get('x1.25', float('nan')):.2f}, refits on bootstrap resamples of "
        f"the subjects at {st.get('bootstrap_ari_mean', float('nan')):.2f}"
        + (f", and the ARI against the exercise falls to {double['segment_ari']:.3f} at "
           "twice the threshold" if double else "") + ".")
    add(f"- k-means on each segment's channel means (posture) alone reaches "
        f"{km['posture']:.3f}, k-means on the mean-centred segments (shape, what the paper's "
        f"MDSSB sees: the arm's orientation, gravity in the accelerometer, never reaches it) "
        f"{km['shape']:.3f}: these exercises differ "
        + ("mostly in posture" if km["posture"] > km["shape"] else "in shape as much as in "
           "posture")
        + ", and the +level representations give the posture back to MDSSB with the weight "
        "of the rest.")
    add(f"- MDSSB (shape) finds {base['clusters']} clusters for 7 exercises: a cluster is one "
        f"{L_SEG / FS:g}-s phase of a repetition, shared between exercises, not an exercise, "
        "and ARI charges for that; the HMM with as many states drops for the same reason, "
        f"to {hmm_k['sample_ari']:.3f} from {(hmm7_coarse or hmm7)['sample_ari']:.3f} with 7 "
        "states at the same rate.")
    rule = (base["model"].m_sim_search_ or {}).get("rule", "the automatic rule")
    add(f"- Shape's largest cluster holds {base['largest']:.0%} of the segments, and its "
        f"mean is almost flat (energy {base['largest_energy']:.1%} of m_sim). A segment whose "
        f"own energy is below m_sim lies within m_sim of a flat mean, and with m_sim from "
        f"'{rule}' that is {base['quiet']:.0%} of the segments: the quieter part of every "
        f"exercise can pool in one 'quiet' cluster, whatever the exercise. For {best_rep} "
        f"the largest cluster holds {top['largest']:.0%}.\n")
    add(f"Total run time {time.perf_counter() - t_start:.0f} s.\n")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="also write the markdown to this file")
    parser.add_argument("--cutoff", type=float, default=DEFAULTS["cutoff"],
                        help="low-pass cut-off, Hz")
    parser.add_argument("--seed", type=int, default=SEED, help="seed of the shuffled orders")
    parser.add_argument("--hmm-step", type=int, default=DEFAULTS["hmm_step"],
                        help="decimation of the 7-state HMM's input (1 = full 50 Hz)")
    parser.add_argument("--hmm-k-step", type=int, default=DEFAULTS["hmm_k_step"],
                        help="decimation of the many-state HMM's input (1 = full 50 Hz)")
    parser.add_argument("--hmm-k-iter", type=int, default=DEFAULTS["hmm_k_iter"],
                        help="EM iterations of the many-state HMM (the 7-state one runs 50)")
    parser.add_argument("--ticc-step", type=int, default=DEFAULTS["ticc_step"],
                        help="decimation of TICC's input (its window spans l_seg samples)")
    parser.add_argument("--cpd-step", type=int, default=DEFAULTS["cpd_step"],
                        help="decimation of the change-point segmenter's input")
    args = parser.parse_args(argv)
    text = report(args)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
