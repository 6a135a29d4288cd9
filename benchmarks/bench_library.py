"""Paper-scale and 100x-scale fit benchmark, and MDSSB against hmmlearn's GaussianHMM.

Run one scale per process so peak memory is that scale's own:

    .venv/bin/python benchmarks/bench_library.py --scale 1 --hmm
    .venv/bin/python benchmarks/bench_library.py --scale 10
    .venv/bin/python benchmarks/bench_library.py --scale 100

Scale 1 is the study's library: 110 extractions of 60 s at 100 Hz (synthetic, raw pose
and wrench in a sensor frame, so preprocessing does its full work). Generating the raw
data is not timed; preprocessing and the fit are. From scale 10 on, features are kept
as float32 (the fit reads them one extraction at a time as float64), so memory is the
fit's and not the raw data's.
"""

from __future__ import annotations

import argparse
import json

import _common  # noqa: F401  (one core, path)
import numpy as np

from mdssb import MDSSB, preprocess, synthetic

PAPER_EXTRACTIONS = 110
DURATION_S = 60.0


def teeth(n: int, seed: int) -> list[int]:
    base = [e.tooth for e in synthetic.library(PAPER_EXTRACTIONS, seed=seed)]
    return [base[i % len(base)] for i in range(n)]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scale", type=int, default=1)
    parser.add_argument("--m-sim", type=float, default=None,
                        help="fixed threshold; default: choose with 'auto' on the paper scale")
    parser.add_argument("--hmm", action="store_true", help="also time hmmlearn's GaussianHMM")
    args = parser.parse_args()
    n = PAPER_EXTRACTIONS * args.scale
    store = np.float64 if args.scale == 1 else np.float32
    features, prep_s = [], 0.0
    for i, code in enumerate(teeth(n, seed=0)):
        raw = synthetic.extraction(code, seed=i, duration_s=DURATION_S)
        with _common.Timer() as t:
            x = preprocess(raw)
        prep_s += t.seconds
        features.append(x.astype(store, copy=False))
        del raw
    samples = sum(len(x) for x in features)
    m_sim = args.m_sim
    auto_s = None
    if m_sim is None:
        paper = features[:PAPER_EXTRACTIONS]
        with _common.Timer() as t:
            auto = MDSSB(m_sim="auto").fit(paper)
        auto_s = t.seconds
        m_sim = auto.m_sim_
        del auto
    with _common.Timer() as t:
        model = MDSSB(m_sim=m_sim).fit(features)
    fit_s = t.seconds
    result = {
        "scale": args.scale, "extractions": n, "samples": samples, "m_sim": m_sim,
        "preprocess_s": round(prep_s, 3), "fit_s": round(fit_s, 3),
        "preprocess_plus_fit_s": round(prep_s + fit_s, 3),
        "auto_fit_paper_scale_s": None if auto_s is None else round(auto_s, 3),
        "clusters": len(model.clusters_), "primitives": len(model.primitives_),
        "samples_per_s": round(samples / (prep_s + fit_s)),
        "peak_rss_mb": round(_common.peak_rss_mb()),
    }
    if args.hmm:
        from hmmlearn.hmm import GaussianHMM

        stacked = np.concatenate(features)
        hmm = GaussianHMM(n_components=5, n_iter=10, tol=0.0, random_state=0)
        with _common.Timer() as t:
            hmm.fit(stacked, lengths=[len(x) for x in features])
        result["hmm_fit_s"] = round(t.seconds, 3)
        result["hmm_over_mdssb_fit"] = round(t.seconds / fit_s, 1)
        result["hmm_over_mdssb_preprocess_plus_fit"] = round(t.seconds / (prep_s + fit_s), 1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
