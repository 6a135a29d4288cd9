"""Throughput of the streaming labeller in process, on one core.

    .venv/bin/python benchmarks/bench_stream.py

A 10-minute synthetic recording (60,000 samples) is pushed in batches of different
sizes; the figure is raw samples labelled per second of CPU, including every event.
"""

from __future__ import annotations

import json

import _common

from mdssb import MDSSB, preprocess, synthetic
from mdssb.stream import StreamingLabeller


def run(model, e, batch: int) -> dict:
    labeller = StreamingLabeller(model, tooth_frame=e.tooth_frame)
    events = 0
    with _common.Timer() as t:
        for i in range(0, len(e.t), batch):
            j = i + batch
            events += len(labeller.push(e.t[i:j], e.position[i:j], e.quaternion[i:j],
                                        e.force[i:j], e.torque[i:j]))
        events += len(labeller.end())
    return {"batch": batch, "samples_per_s": round(len(e.t) / t.seconds),
            "windows": labeller.n_segments, "events": events}


def main():
    library = synthetic.library(110, seed=0)
    model = MDSSB(m_sim="auto", n_bootstrap=0).fit([preprocess(e) for e in library])
    e = synthetic.extraction(13, seed=42, duration_s=600.0)
    rows = [run(model, e, batch) for batch in (1, 10, 100, 1000, 10_000, 60_000)]
    batch_prep = []
    for _ in range(3):
        with _common.Timer() as t:
            preprocess(e)
        batch_prep.append(len(e.t) / t.seconds)
    print(json.dumps({"recording_samples": len(e.t), "rows": rows,
                      "batch_preprocess_samples_per_s": round(max(batch_prep))}))


if __name__ == "__main__":
    main()
