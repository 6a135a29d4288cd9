"""CPU of the live work thread's path for N sessions, without Zenoh, HTTP or a database.

    .venv/bin/python benchmarks/bench_work_thread.py --sessions 250 --seconds 10

N `SessionCore`s of one library (40 synthetic expert extractions), each fed a synthetic
recording as a rig sends it, 5 rows a binary message every 50 ms, the sessions' messages
spread over the five 10 ms ticks of a message; `LabellingLoop.tick`, on a simulated
clock, takes each tick's messages from its inbox as its work thread does (decode,
order, label in one batch, feedback), publishing to a function that only encodes the
JSON. Reported: the CPU seconds of those ticks per simulated second, how many windows
were labelled, and a digest of every session's labels and primitive instances, so
that two versions of the code can be shown to label alike; and the time the garbage
collector took, its full collections and the longest of them (what a labelling
process's every session waits for). One core, as the other in-process benchmarks.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import queue
import time

import _common  # noqa: F401  (one core, no BLAS threads)
import numpy as np
from _service import TEETH

from mdssb import MDSSB, analysis, preprocess_many, synthetic, teeth
from service.live.core import SessionCore, SessionSetup
from service.live.labelling import LabellingLoop
from service.live.timing import Busy
from service.live.wire import session_key
from service.tools.rig import rows_of

BATCH = 5


class Sessions:
    """What `LabellingLoop` asks of `OwnedSessions`, for sessions that are all here."""

    def __init__(self, cores: dict[str, SessionCore]):
        self.cores, self.known = cores, {}

    def snapshot(self) -> dict[str, SessionCore]:
        return dict(self.cores)


def collections() -> list[tuple[int, float]]:
    """(generation, seconds) of every garbage collection from now on, with what was
    made so far frozen out of the collector, as the service does after its start."""
    gc.collect()
    gc.freeze()
    pauses, started = [], [0.0]

    def timed(phase, info):
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses.append((info["generation"], time.perf_counter() - started[0]))

    gc.callbacks.append(timed)
    return pauses


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sessions", type=int, default=250)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    experts = synthetic.library(40, seed=0)
    model = MDSSB(m_sim="auto", n_bootstrap=0).fit(preprocess_many(experts))
    table = analysis.prevalence_by_movement(
        model.sample_labels_, [e.group for e in experts], [p.kind for p in model.primitives_],
        n_bootstrap=0)
    recordings = [synthetic.extraction(tooth, seed=100 + i, duration_s=args.seconds + 5)
                  for i, tooth in enumerate(TEETH)]
    rows = [rows_of(e) for e in recordings]
    cores = {}
    for k in range(args.sessions):
        e = recordings[k % len(TEETH)]
        tooth = teeth.tooth(e.tooth)
        setup = SessionSetup(id=f"s{k}", tooth=tooth.fdi, group=tooth.group,
                             tooth_name=tooth.name, tooth_frame=e.tooth_frame)
        cores[setup.id] = SessionCore(setup, model, table)
    published, inbox, now = [], queue.SimpleQueue(), [0.0]

    def publish(session_id, channel, payload, seal):
        if payload:  # as Transport.publish: nothing for an empty payload
            published.append(json.dumps(payload).encode())

    loop = LabellingLoop(inbox, Sessions(cores), publish, Busy(), clock=lambda: now[0])
    keys = [session_key(session_id, "samples") for session_id in cores]
    cpu = 0.0
    pauses = collections()
    for tick in range(int(args.seconds * 100)):
        if tick % 100 == 0:  # what the store thread takes every second
            for core in cores.values():
                core.take_unstored()
        first, now[0] = tick // BATCH * BATCH, tick / 100
        for k in range(tick % BATCH, args.sessions, BATCH):
            inbox.put((keys[k], np.ascontiguousarray(rows[k % len(TEETH)][first:first + BATCH],
                                                     dtype="<f8").tobytes(), now[0]))
        started = time.process_time()
        loop.tick(timeout=0)
        cpu += time.process_time() - started
    gc.callbacks.clear()
    labels = [[core.labeller.segment_labels,
               [(p["primitive"], p["start"], p["end"]) for p in core.labeller.primitives]]
              for core in cores.values()]
    print(json.dumps({
        "sessions": args.sessions, "seconds": args.seconds,
        "cpu_per_s": round(cpu / args.seconds, 3),
        "cpu_ms_per_session_s": round(1000 * cpu / args.seconds / args.sessions, 3),
        "windows": sum(core.labeller.n_segments for core in cores.values()),
        "messages_published": len(published),
        "gc_ms_per_s": round(1000 * sum(p for _, p in pauses) / args.seconds, 2),
        "full_collections": sum(1 for generation, _ in pauses if generation == 2),
        "full_collection_max_ms": round(1000 * max(
            [p for generation, p in pauses if generation == 2], default=0.0), 1),
        "labels_digest": hashlib.sha1(json.dumps(labels).encode()).hexdigest()[:12]}))


if __name__ == "__main__":
    main()
