"""Validate ``MDSSB(m_sim="auto")`` on real human motion with per-sample ground truth.

Run as ``.venv/bin/python benchmarks/validate_watch.py [--out PATH]``. Prints a markdown
section for docs/benchmarks.md to stdout (and writes it to PATH with ``--out``; no other
file is written). About one and a half minutes on a busy 2-core machine.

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
  second harmonic pass);
* ``MDSSB(l_seg, m_sim="auto", fs=50, n_bootstrap=10)`` on the 10 streams; ARI of the
  segment labels (outliers -1 a class of their own) against each segment's majority
  exercise, and per sample (each sample takes its segment's label; the tail shorter than
  one segment at the end of a stream is left out);
* fixed thresholds at x0.25, x0.5, x2 and x4 the automatic one, to show where "auto"
  lands on the ARI-versus-threshold curve;
* hmmlearn's ``GaussianHMM(covariance_type="diag", n_iter=50, random_state=0)`` with 7
  states and with as many states as MDSSB found, fitted on all streams (``lengths=``) and
  Viterbi-decoded (``implementation="scaling"``, hmmlearn's faster equivalent of the
  log-space forward-backward), states repeated back to 50 Hz. To fit the time budget
  the HMMs see the same features decimated: 5x (10 Hz, ``--hmm-step``) for 7 states, 10x
  (5 Hz, ``--hmm-k-step``) for the many-state one, whose cost per sample grows with the
  square of the states; a 7-state fit at that rate is reported too, to show what the
  coarser rate costs. The many-state HMM runs 20 EM iterations (``--hmm-k-iter``), not
  50: on this data its ARI at 50 was 0.133 against 0.131 at 20, for 2.5x the time.
  ``--hmm-step 1 --hmm-k-step 1 --hmm-k-iter 50`` fits both at 50 Hz with 50 iterations
  (many times slower);
* two context rows: k-means (k=7) on each segment's channel means (the posture, which
  MDSSB's per-segment mean-centring removes by design) and on the mean-centred segments
  themselves (the shape, the only thing MDSSB sees).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import sys
import time
from pathlib import Path

import numpy as np

from mdssb import MDSSB, adjusted_rand_index, lowpass

FS = 50.0
SEED = 0
L_SEG = 50
OTHER_L_SEG = (25, 100)
FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
N_PERMUTATIONS = 20
CHANNELS = ("ax", "ay", "az", "wx", "wy", "wz")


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


def segment_majority(truth, l_seg: int) -> np.ndarray:
    """Majority truth of every full segment of every stream, concatenated."""
    out = []
    for t in truth:
        n = len(t) // l_seg
        blocks = np.asarray(t[: n * l_seg]).reshape(n, l_seg)
        out.append(np.array([np.bincount(b).argmax() for b in blocks], dtype=np.int64))
    return np.concatenate(out)


def sample_level(segment_labels, l_seg: int) -> np.ndarray:
    """Each segment's label repeated over its samples (tails left out), concatenated."""
    return np.concatenate([np.repeat(np.asarray(s), l_seg) for s in segment_labels])


def covered_truth(truth, l_seg: int) -> np.ndarray:
    return np.concatenate([t[: len(t) // l_seg * l_seg] for t in truth])


def null_bound(labels, truth, n=N_PERMUTATIONS, seed=SEED) -> float:
    """Largest ARI of ``n`` random permutations of ``labels`` against ``truth``."""
    rng = np.random.default_rng(seed)
    return max(adjusted_rand_index(rng.permutation(labels), truth) for _ in range(n))


def fit_mdssb(features, truth, l_seg, m_sim, n_bootstrap=10) -> dict:
    t0 = time.perf_counter()
    model = MDSSB(l_seg=l_seg, m_sim=m_sim, fs=FS, n_bootstrap=n_bootstrap).fit(
        features, channels=CHANNELS)
    seconds = time.perf_counter() - t0
    labels = np.concatenate(model.segment_labels_)
    seg_truth = segment_majority(truth, l_seg)
    kept = labels[labels >= 0]
    centred = [x[: len(x) // l_seg * l_seg].reshape(-1, l_seg, x.shape[1]) for x in features]
    energy = np.concatenate([np.mean((c - c.mean(axis=1, keepdims=True)) ** 2, axis=(1, 2))
                             for c in centred])
    biggest = int(np.bincount(kept).argmax()) if kept.size else None
    return {
        "model": model,
        "seconds": seconds,
        "m_sim": model.m_sim_,
        "clusters": len(model.clusters_),
        "outliers": float(np.mean(labels < 0)),
        "largest": float(np.bincount(kept).max() / len(labels)) if kept.size else 0.0,
        "quiet": float(np.mean(energy < model.m_sim_)),  # segments within m_sim of flat
        # Energy (mean square) of the largest cluster's mean, as a share of m_sim.
        "largest_energy": (float(np.mean(model.clusters_[biggest] ** 2)) / model.m_sim_
                           if biggest is not None else float("nan")),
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
    # Back to 50 Hz, then the samples MDSSB labels (full segments) only.
    per_sample = [np.repeat(s, step)[: len(f) // l_seg * l_seg]
                  for s, f in zip(states, features, strict=True)]
    majority = [np.array([np.bincount(b).argmax() for b in s.reshape(-1, l_seg)])
                for s in per_sample]
    history = list(hmm.monitor_.history)
    return {
        "seconds": seconds,
        "iterations": int(hmm.monitor_.iter),
        # Last log-likelihood gain, relative to the log-likelihood.
        "gain": (float((history[-1] - history[-2]) / abs(history[-1]))
                 if len(history) > 1 else float("nan")),
        "tol_reached": len(history) > 1 and history[-1] - history[-2] < hmm.tol,
        "used": int(len(np.unique(np.concatenate(states)))),
        "sample_ari": adjusted_rand_index(np.concatenate(per_sample),
                                          covered_truth(truth, l_seg)),
        "segment_ari": adjusted_rand_index(np.concatenate(majority),
                                           segment_majority(truth, l_seg)),
    }


def kmeans_context(features, truth, l_seg) -> dict:
    from sklearn.cluster import KMeans

    segs = np.concatenate([f[: len(f) // l_seg * l_seg].reshape(-1, l_seg, f.shape[1])
                           for f in features])
    seg_truth = segment_majority(truth, l_seg)
    posture = segs.mean(axis=1)
    shape = (segs - posture[:, None, :]).reshape(len(segs), -1)
    out = {}
    for name, x in (("posture", posture), ("shape", shape)):
        labels = KMeans(7, n_init=3, random_state=0).fit_predict(x)
        out[name] = adjusted_rand_index(labels, seg_truth)
    return out


def fmt(x, digits=3) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def stability_cells(model) -> tuple[str, str]:
    st = getattr(model, "stability_", None)
    if not st:
        return "n/a", "n/a"
    neighbours = ", ".join(f"{k} {v:.2f}" for k, v in st.get("neighbour_ari", {}).items())
    boot = f"{st['bootstrap_ari_mean']:.2f} ± {st['bootstrap_ari_std']:.2f}"
    return neighbours or "n/a", boot


def report(args) -> str:
    t_start = time.perf_counter()
    data = load_watch()
    features, truth, _ = subject_streams(data, args.cutoff, args.seed)
    n_samples = sum(len(f) for f in features)
    lines = []
    add = lines.append
    cmd = "`.venv/bin/python benchmarks/validate_watch.py"
    settings = (args.cutoff, args.seed, args.hmm_step, args.hmm_k_step, args.hmm_k_iter)
    if settings != (2.0, SEED, 5, 10, 20):
        cmd += (f" --cutoff {args.cutoff:g} --seed {args.seed} --hmm-step {args.hmm_step}"
                f" --hmm-k-step {args.hmm_k_step} --hmm-k-iter {args.hmm_k_iter}")
    add("## Real motion: smartwatch shoulder exercises (seglearn)\n")
    add(f"Command: {cmd}`\n")
    add(
        f"Data: seglearn's `watch_dataset.npy`, {len(data['X'])} recordings of a 6-axis wrist "
        f"IMU at 50 Hz, {len(np.unique(data['subject']))} subjects x "
        f"{len(data['y_labels'])} exercises ({', '.join(data['y_labels'])}) x 2 arms, one "
        "exercise per recording. Each subject's 14 recordings are concatenated in a seeded "
        f"shuffled order (seed {args.seed}) into one stream ({n_samples} samples in all), so "
        "the per-sample truth is the exercise of the recording a sample came from. Features: "
        "the 6 channels z-scored over the whole dataset, then a zero-phase 4th-order "
        f"Butterworth low-pass at {args.cutoff:g} Hz (the repetition rhythm is 0.4-1.2 Hz). "
        "ARI is against the exercise (7 classes); outliers (-1) count as one more class; "
        "'segment' compares each segment's label with its majority exercise, 'sample' gives "
        "every sample its segment's label (stream tails shorter than a segment left out). "
        f"Chance is the largest ARI of {N_PERMUTATIONS} permutations of the labels.\n"
    )

    # MDSSB auto at three segment lengths.
    auto = {}
    for l_seg in (L_SEG, *OTHER_L_SEG):
        auto[l_seg] = fit_mdssb(features, truth, l_seg, "auto", n_bootstrap=10)
    add('### MDSSB, `m_sim="auto"`\n')
    add("| l_seg | m_sim_ | clusters | outlier share | largest cluster share | segment ARI "
        "| sample ARI | chance (max of 20) | neighbour-threshold ARI | bootstrap ARI "
        "(mean ± sd, 10) | fit s |")
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    for l_seg, r in auto.items():
        neighbours, boot = stability_cells(r["model"])
        add(f"| {l_seg} ({l_seg / FS:g} s) | {r['m_sim']:.4g} | {r['clusters']} "
            f"| {r['outliers']:.2f} | {r['largest']:.2f} | {r['segment_ari']:.3f} "
            f"| {r['sample_ari']:.3f} | {r['null']:.4f} | {neighbours} | {boot} "
            f"| {r['seconds']:.1f} |")
    add("")

    # Threshold curve around the automatic choice.
    base = auto[L_SEG]
    curve = []
    for factor in FACTORS:
        r = base if factor == 1.0 else fit_mdssb(
            features, truth, L_SEG, base["m_sim"] * factor, n_bootstrap=0)
        curve.append((factor, r))
    best_factor, best = max(curve, key=lambda fr: fr[1]["segment_ari"])
    add(f"### Where auto lands: fixed thresholds around it (l_seg={L_SEG})\n")
    add("| m_sim | x auto | clusters | outlier share | largest cluster share | segment ARI "
        "| sample ARI | fit s |")
    add("|---|---|---|---|---|---|---|---|")
    for factor, r in curve:
        tag = " (auto)" if factor == 1.0 else ""
        tag += " (best)" if factor == best_factor else ""
        add(f"| {r['m_sim']:.4g} | x{factor:g}{tag} | {r['clusters']} | {r['outliers']:.2f} "
            f"| {r['largest']:.2f} | {r['segment_ari']:.3f} | {r['sample_ari']:.3f} "
            f"| {r['seconds']:.1f} |")
    add("")

    # Baselines.
    hmm7 = fit_hmm(features, truth, 7, L_SEG, args.hmm_step)
    hmm7_coarse = (fit_hmm(features, truth, 7, L_SEG, args.hmm_k_step)
                   if args.hmm_k_step != args.hmm_step else None)
    hmm_k = fit_hmm(features, truth, base["clusters"], L_SEG, args.hmm_k_step,
                    args.hmm_k_iter)
    km = kmeans_context(features, truth, L_SEG)
    add(f"### Against baselines on the same features (segments of {L_SEG} samples)\n")
    add("| method | states / clusters | sample ARI | segment ARI | fit s |")
    add("|---|---|---|---|---|")
    add(f'| MDSSB `m_sim="auto"` (incl. the stability report) | {base["clusters"]} '
        f'| {base["sample_ari"]:.3f} | {base["segment_ari"]:.3f} | {base["seconds"]:.1f} |')
    add(f"| MDSSB, best fixed threshold above (oracle, x{best_factor:g}) | {best['clusters']} "
        f"| {best['sample_ari']:.3f} | {best['segment_ari']:.3f} | {best['seconds']:.1f} |")
    rows = [("7", hmm7, 7, args.hmm_step)]
    if hmm7_coarse is not None:
        rows.append(("7", hmm7_coarse, 7, args.hmm_k_step))
    rows.append((f"{base['clusters']} (as many as MDSSB's clusters)", hmm_k,
                 base["clusters"], args.hmm_k_step))
    for name, h, n, step in rows:
        stop = ("converged" if h["tol_reached"] else
                f"{h['iterations']} iterations, last gain {h['gain']:.1e} of log L")
        add(f"| GaussianHMM, {name} states, diag, at {FS / step:g} Hz ({stop}) "
            f"| {n} ({h['used']} used) | {h['sample_ari']:.3f} | {h['segment_ari']:.3f} "
            f"| {h['seconds']:.1f} |")
    add(f"| context: k-means (k=7) on each segment's channel means (posture) | 7 | - "
        f"| {km['posture']:.3f} | - |")
    add(f"| context: k-means (k=7) on the mean-centred segments (shape) | 7 | - "
        f"| {km['shape']:.3f} | - |")
    add("")
    add("The HMMs see the features decimated to fit the time budget (the low-passed signal "
        "has little above 5 Hz) and their states are repeated back to 50 Hz; their sample "
        "ARI covers the same samples as MDSSB's (stream tails shorter than a segment left "
        f"out). The {base['clusters']}-state HMM runs {args.hmm_k_iter} EM iterations "
        "(its ARI barely moves from 20 to 50); `--hmm-step 1 --hmm-k-step 1 --hmm-k-iter 50` "
        "fits both at 50 Hz with 50 iterations, many times slower.\n")

    # Interpretation, from the numbers above.
    worse = [f"x{f:g}" for f, r in curve if f != 1.0 and r["segment_ari"] < base["segment_ari"]]
    if best_factor == 1.0:
        lands = "is the best of the fixed thresholds tried"
    else:
        lands = (f"is {best['segment_ari'] - base['segment_ari']:.3f} ARI below the best "
                 f"fixed threshold tried (x{best_factor:g})")
    by_length = max(auto, key=lambda k: auto[k]["segment_ari"])
    st = base["model"].stability_ or {}
    neighbour = st.get("neighbour_ari", {})
    double = dict(curve).get(2.0)
    add("**Reading.**\n")
    verdict = ("a sensible one" if base["segment_ari"] >= 0.8 * best["segment_ari"]
               else "not the best one")
    add(f"- The automatic threshold is {verdict} on this data: the labels carry the "
        f"exercise far above chance (segment ARI {base['segment_ari']:.3f} against a "
        f"permutation maximum of {base['null']:.4f}), and auto {lands}"
        + (f"; {', '.join(worse)} do worse" if worse else "")
        + f". Of the three segment lengths, {by_length} samples scores best "
        f"({auto[by_length]['segment_ari']:.3f}).")
    shaky = min(neighbour.get("x0.8", 0.0), neighbour.get("x1.25", 0.0),
                st.get("bootstrap_ari_mean", 0.0)) < 0.8
    add(f"- The labels themselves are {'only moderately' if shaky else 'fairly'} stable: "
        "those at x0.8 and x1.25 the threshold agree with the chosen ones at ARI "
        f"{neighbour.get('x0.8', float('nan')):.2f}"
        f" and {neighbour.get('x1.25', float('nan')):.2f}, refits on bootstrap resamples of "
        f"the subjects at {st.get('bootstrap_ari_mean', float('nan')):.2f}"
        + (f", and the ARI against the exercise falls to {double['segment_ari']:.3f} at "
           "twice the threshold" if double else "") + ".")
    gap = hmm7["sample_ari"] - base["sample_ari"]
    add("- In absolute terms MDSSB recovers "
        + ("little" if base["sample_ari"] < 0.3 else "much") + " of the exercise"
        + (", and is clearly worse than the HMM" if gap > 0.05 else "")
        + f": the 7-state GaussianHMM reaches a sample ARI of {hmm7['sample_ari']:.3f} "
        f"against MDSSB's {base['sample_ari']:.3f}. k-means on each segment's channel means "
        f"(posture) alone reaches {km['posture']:.3f}, while k-means on the mean-centred "
        f"segments, the only thing MDSSB sees (it mean-centres every segment by design, so "
        f"the arm's orientation, gravity in the accelerometer, never reaches it), reaches "
        f"{km['shape']:.3f}. These exercises differ mostly in posture, which MDSSB's "
        "primitives (shapes of motion) leave out.")
    add(f"- MDSSB finds {base['clusters']} clusters for 7 exercises: a cluster is one "
        f"{L_SEG / FS:g}-s phase of a repetition, shared between exercises, not an exercise, "
        "and ARI charges for that; the HMM with as many states drops for the same reason, "
        f"to {hmm_k['sample_ari']:.3f} from {(hmm7_coarse or hmm7)['sample_ari']:.3f} with 7 "
        "states at the same rate.")
    rule = (base["model"].m_sim_search_ or {}).get("rule", "the automatic rule")
    add(f"- The largest cluster holds {base['largest']:.0%} of the segments, and its mean is "
        f"almost flat (energy {base['largest_energy']:.1%} of m_sim). A segment whose own "
        f"energy is below m_sim lies within m_sim of a flat mean, and with m_sim from "
        f"'{rule}' that is {base['quiet']:.0%} of the segments: the quieter part of every "
        "exercise can pool in one 'quiet' cluster, whatever the exercise.")
    add(f"- Time: {base['seconds']:.1f} s for the MDSSB fit with its stability report, "
        f"{hmm7['seconds']:.1f} s for the 7-state HMM at {FS / args.hmm_step:g} Hz "
        f"and {hmm_k['seconds']:.1f} s for the {base['clusters']}-state one at "
        f"{FS / args.hmm_k_step:g} Hz.\n")
    add(f"Total run time {time.perf_counter() - t_start:.0f} s.\n")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="also write the markdown to this file")
    parser.add_argument("--cutoff", type=float, default=2.0, help="low-pass cut-off, Hz")
    parser.add_argument("--seed", type=int, default=SEED, help="seed of the shuffled orders")
    parser.add_argument("--hmm-step", type=int, default=5,
                        help="decimation of the 7-state HMM's input (1 = full 50 Hz)")
    parser.add_argument("--hmm-k-step", type=int, default=10,
                        help="decimation of the many-state HMM's input (1 = full 50 Hz)")
    parser.add_argument("--hmm-k-iter", type=int, default=20,
                        help="EM iterations of the many-state HMM (the 7-state one runs 50)")
    args = parser.parse_args(argv)
    text = report(args)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
