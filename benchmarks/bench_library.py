"""Paper-scale and 100x-scale fit benchmark, per representation, and against hmmlearn.

    .venv/bin/python benchmarks/bench_library.py --scales 1 --hmm
    .venv/bin/python benchmarks/bench_library.py --scales 1,100
    .venv/bin/python benchmarks/bench_library.py --scales 1 --representations shape,spectrum

Scale 1 is the study's library: 110 extractions of 60 s at 100 Hz (synthetic, raw pose
and wrench in a sensor frame, so preprocessing does its full work). Generating the raw
data is not timed; preprocessing and the fit are. Several scales run in one process,
smallest first, so their times are compared under the same conditions; peak memory is
the process's, i.e. the largest scale's. Features are kept as float32 (the fit reads
them one extraction at a time as float64), so memory is the fit's, not the raw data's.

Representations (``--representations``, default all four): the library is preprocessed
once per scale, and every representation is fitted on those same features, so their
preprocessing + fit differ by the fit alone. Each representation's ``m_sim`` is chosen
once with ``"auto"`` on the smallest library (that fit, with its stability report, is
timed as ``auto_fit_s``) and then fixed for the timed fit, which for ``"shape"`` is the
paper's code path exactly as before this option. With ``--repeats N`` the fixed fits run
N rounds, the representations taking turns within a round (so a slow minute of the
machine hits them alike), and each reports its median. One JSON line per scale and
representation, then the ratios: each representation's to ``"shape"`` at every scale,
and each scale's to the smallest.
"""

from __future__ import annotations

import argparse
import json

import _common  # noqa: F401  (one core, path)
import numpy as np

from mdssb import MDSSB, preprocess_many, synthetic
from mdssb._represent import REPRESENTATIONS

PAPER_EXTRACTIONS = 110
DURATION_S = 60.0


def teeth(n: int, seed: int) -> list[int]:
    base = [e.tooth for e in synthetic.library(PAPER_EXTRACTIONS, seed=seed)]
    return [base[i % len(base)] for i in range(n)]


def prepare(scale: int) -> tuple[list[np.ndarray], float]:
    """The library's features (float32) and the seconds spent preprocessing them."""
    n = PAPER_EXTRACTIONS * scale
    features, prep_s = [], 0.0
    codes = teeth(n, seed=0)
    # Raw data is made and preprocessed one study-sized batch at a time, so only the
    # features of the whole library are held.
    for lo in range(0, n, PAPER_EXTRACTIONS):
        raw = [synthetic.extraction(code, seed=lo + i, duration_s=DURATION_S)
               for i, code in enumerate(codes[lo:lo + PAPER_EXTRACTIONS])]
        with _common.Timer() as t:
            batch = preprocess_many(raw)
        prep_s += t.seconds
        features.extend(x.astype(np.float32) for x in batch)
        del raw, batch
    return features, prep_s


def run(scale: int, m_sims: dict, hmm: bool, representations, repeats: int = 1) -> list[dict]:
    """One result per representation; ``m_sims`` (per representation) is filled if empty."""
    n = PAPER_EXTRACTIONS * scale
    features, prep_s = prepare(scale)
    samples = sum(len(x) for x in features)
    auto_s = {}
    for rep in representations:
        if rep not in m_sims:
            with _common.Timer() as t:
                auto = MDSSB(m_sim="auto", representation=rep).fit(features)
            auto_s[rep] = t.seconds
            m_sims[rep] = auto.m_sim_
            del auto
    fit_s = {rep: [] for rep in representations}
    models = {}
    for _ in range(repeats):
        for rep in representations:
            with _common.Timer() as t:
                model = MDSSB(m_sim=m_sims[rep], representation=rep).fit(features)
            fit_s[rep].append(t.seconds)
            models[rep] = (len(model.clusters_), len(model.primitives_))
            del model
    results = []
    for rep in representations:
        fit = float(np.median(fit_s[rep]))
        result = {
            "scale": scale, "representation": rep, "extractions": n, "samples": samples,
            "m_sim": m_sims[rep],
            "preprocess_s": round(prep_s, 3), "fit_s": round(fit, 3),
            "preprocess_plus_fit_s": round(prep_s + fit, 3),
            "auto_fit_s": round(auto_s[rep], 3) if rep in auto_s else None,
            "clusters": models[rep][0], "primitives": models[rep][1],
            "samples_per_s": round(samples / (prep_s + fit)),
            "peak_rss_mb": round(_common.peak_rss_mb()),
        }
        if repeats > 1:
            result["fit_s_runs"] = [round(s, 3) for s in fit_s[rep]]
        results.append(result)
    if hmm:
        from hmmlearn.hmm import GaussianHMM

        stacked = np.concatenate(features).astype(np.float64)
        model = GaussianHMM(n_components=5, n_iter=10, tol=0.0, random_state=0)
        with _common.Timer() as t:
            model.fit(stacked, lengths=[len(x) for x in features])
        # Against the paper's representation where it ran, else the first one.
        ref = next((r for r in results if r["representation"] == "shape"), results[0])
        ref["hmm_fit_s"] = round(t.seconds, 3)
        ref["hmm_over_mdssb_fit"] = round(t.seconds / ref["fit_s"], 1)
        ref["hmm_over_mdssb_preprocess_plus_fit"] = round(
            t.seconds / ref["preprocess_plus_fit_s"], 1)
    return results


def parse_representations(text: str) -> list[str]:
    reps = [r.strip() for r in text.split(",") if r.strip()]
    unknown = [r for r in reps if r not in REPRESENTATIONS]
    if unknown or not reps:
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated subset of {','.join(REPRESENTATIONS)}, got {text!r}")
    return list(dict.fromkeys(reps))


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--scales", default="1", help="comma-separated multiples of the study")
    parser.add_argument("--hmm", action="store_true", help="also time hmmlearn's GaussianHMM")
    parser.add_argument("--representations", type=parse_representations,
                        default=list(REPRESENTATIONS),
                        help="comma-separated representations to fit (default: all four)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="rounds of the timed fits; each reports its median")
    args = parser.parse_args(argv)
    scales = sorted(int(s) for s in args.scales.split(","))
    m_sims = {}  # each representation's threshold: chosen once, on the smallest library
    by_scale = {}
    for scale in scales:
        results = run(scale, m_sims, args.hmm and scale == scales[0], args.representations,
                      max(1, args.repeats))
        by_scale[scale] = {r["representation"]: r for r in results}
        for r in results:
            print(json.dumps(r), flush=True)
    for scale, results in by_scale.items():
        shape = results.get("shape")
        for rep, r in results.items():
            if shape is None or rep == "shape":
                continue
            print(json.dumps({
                "scale": scale, "representation": rep,
                "fit_ratio_vs_shape": round(r["fit_s"] / shape["fit_s"], 2),
                "preprocess_plus_fit_ratio_vs_shape":
                    round(r["preprocess_plus_fit_s"] / shape["preprocess_plus_fit_s"], 2),
            }))
    base = by_scale[scales[0]]
    for scale in scales[1:]:
        for rep, r in by_scale[scale].items():
            print(json.dumps({
                "scale": r["scale"], "representation": rep,
                "time_ratio_vs_scale_" + str(scales[0]):
                    round(r["preprocess_plus_fit_s"] / base[rep]["preprocess_plus_fit_s"], 1),
                "fit_ratio": round(r["fit_s"] / base[rep]["fit_s"], 1),
            }))


if __name__ == "__main__":
    main()
