"""Paper-scale and 100x-scale fit benchmark, and MDSSB against hmmlearn's GaussianHMM.

    .venv/bin/python benchmarks/bench_library.py --scales 1 --hmm
    .venv/bin/python benchmarks/bench_library.py --scales 1,100

Scale 1 is the study's library: 110 extractions of 60 s at 100 Hz (synthetic, raw pose
and wrench in a sensor frame, so preprocessing does its full work). Generating the raw
data is not timed; preprocessing and the fit are. Several scales run in one process,
smallest first, so their times are compared under the same conditions; peak memory is
the process's, i.e. the largest scale's. Features are kept as float32 (the fit reads
them one extraction at a time as float64), so memory is the fit's, not the raw data's.
"""

from __future__ import annotations

import argparse
import json

import _common  # noqa: F401  (one core, path)
import numpy as np

from mdssb import MDSSB, preprocess_many, synthetic

PAPER_EXTRACTIONS = 110
DURATION_S = 60.0


def teeth(n: int, seed: int) -> list[int]:
    base = [e.tooth for e in synthetic.library(PAPER_EXTRACTIONS, seed=seed)]
    return [base[i % len(base)] for i in range(n)]


def run(scale: int, m_sim: float | None, hmm: bool) -> dict:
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
    samples = sum(len(x) for x in features)
    auto_s = None
    if m_sim is None:
        with _common.Timer() as t:
            auto = MDSSB(m_sim="auto").fit(features)
        auto_s = t.seconds
        m_sim = auto.m_sim_
        del auto
    with _common.Timer() as t:
        model = MDSSB(m_sim=m_sim).fit(features)
    fit_s = t.seconds
    result = {
        "scale": scale, "extractions": n, "samples": samples, "m_sim": m_sim,
        "preprocess_s": round(prep_s, 3), "fit_s": round(fit_s, 3),
        "preprocess_plus_fit_s": round(prep_s + fit_s, 3),
        "auto_fit_s": None if auto_s is None else round(auto_s, 3),
        "clusters": len(model.clusters_), "primitives": len(model.primitives_),
        "samples_per_s": round(samples / (prep_s + fit_s)),
        "peak_rss_mb": round(_common.peak_rss_mb()),
    }
    if hmm:
        from hmmlearn.hmm import GaussianHMM

        stacked = np.concatenate(features).astype(np.float64)
        model = GaussianHMM(n_components=5, n_iter=10, tol=0.0, random_state=0)
        with _common.Timer() as t:
            model.fit(stacked, lengths=[len(x) for x in features])
        result["hmm_fit_s"] = round(t.seconds, 3)
        result["hmm_over_mdssb_fit"] = round(t.seconds / fit_s, 1)
        result["hmm_over_mdssb_preprocess_plus_fit"] = round(t.seconds / (prep_s + fit_s), 1)
    return result


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scales", default="1", help="comma-separated multiples of the study")
    parser.add_argument("--hmm", action="store_true", help="also time hmmlearn's GaussianHMM")
    args = parser.parse_args()
    scales = sorted(int(s) for s in args.scales.split(","))
    m_sim = None
    results = []
    for scale in scales:
        # The threshold is chosen once, on the smallest library, and kept.
        result = run(scale, m_sim, args.hmm and scale == scales[0])
        m_sim = result["m_sim"]
        results.append(result)
        print(json.dumps(result), flush=True)
    base = results[0]
    for r in results[1:]:
        print(json.dumps({
            "scale": r["scale"],
            "time_ratio_vs_scale_" + str(base["scale"]):
                round(r["preprocess_plus_fit_s"] / base["preprocess_plus_fit_s"], 1),
            "fit_ratio": round(r["fit_s"] / base["fit_s"], 1),
        }))


if __name__ == "__main__":
    main()
