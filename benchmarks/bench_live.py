"""N concurrent live sessions at 100 Hz against the real service, rigs in another process.

    .venv/bin/python benchmarks/bench_live.py --sessions 200 --duration 60
    .venv/bin/python benchmarks/bench_live.py --sessions 50,100,200,300,400 --duration 60
    .venv/bin/python benchmarks/bench_live.py --sessions 1,50,100 --duration 30 --flood
    .venv/bin/python benchmarks/bench_live.py --sessions 500 --duration 40 --max-sessions 250
    .venv/bin/python benchmarks/bench_live.py --sessions 500 --duration 40 --processes 1

Starts `mdssb serve` (SQLite in a temporary folder, Zenoh router on a free loopback
port), stores a library from 40 synthetic expert extractions through a real job, and
for each N starts N sessions over REST. One rig process (`--rig`, plain eclipse-zenoh
in client mode, one Zenoh session per labelling process, as rigs connect to the
endpoints their session's start answered) then streams a synthetic recording into
every session in real time, 5 samples a message (every 50 ms, each sent once its last
sample is due), the sessions' starts spread over one second, and records when each label
event arrives. After the run the sessions are ended and their stored counts compared
with what was sent.

``--flood`` runs the service with tokens, so every session is sealed
(docs/live.md), and runs each N twice, in turn: as above, then with a hostile peer
(tests/service/attacker.py) that starts 3 s into the run: a subscriber to ``mdssb/**``
that never reads, and 400 junk messages of 256 KiB, half on the first sessions' samples
keys, half on keys of sessions that do not exist.

Sessions the service refuses (503, docs/live.md "Admission") are counted and not
streamed. Reported per N: samples sent and stored (lost = sent - stored), the label delay (from
the window's last sample leaving the rig to its segment event arriving; the
look-ahead of 1 s is part of it by design) as p50/p99/max; the part of it that the
service and the network take (from the message holding the sample that readied the
window leaving the rig to the segment event arriving: the rest is the look-ahead and
how the rig's 5-sample messages and jittered clock fall around a window) as
``service_delay_p50/p90/p99_ms``; the CPU seconds of the
service's processes (the instance and the labelling processes it started,
``--processes``; docs/live.md) per second of wall time, together and each, how many
sessions each process labelled, and where the instance's own live threads spent their
time (GET /v1/live).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import TEETH, build_library, served  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service.live.transport import free_port  # noqa: E402
from service.tools.rig import Rig, rows_of  # noqa: E402

LOOKAHEAD_S = 1.0
ATTACKER = os.path.join(os.path.dirname(__file__), "..", "tests", "service", "attacker.py")
BENCH_TOKENS = "admin:bench-admin"
BATCH = 5


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# -- the rig process ----------------------------------------------------------------------


def rig_main(args) -> None:
    """Stream every session in real time from one process; write what arrived."""
    # session id -> [its endpoint (the labelling process's), its token or None: plain]
    given = json.loads(args.sessions_json)
    sessions = list(given)
    recordings = [rows_of(synthetic.extraction(tooth, seed=100 + i, duration_s=args.duration))
                  for i, tooth in enumerate(TEETH)]
    # One Zenoh client session per labelling process, as each rig connects to its own.
    rigs = {endpoint: Rig(endpoint) for endpoint, _ in given.values()}
    rig = {s: rigs[given[s][0]] for s in sessions}
    try:
        rows = {}
        for i, s in enumerate(sessions):
            if given[s][1]:
                rig[s].seal(s, given[s][1])
            rig[s].listen(s)
            rig[s].publisher(s)
            rows[s] = recordings[i % len(recordings)]
        n = len(next(iter(rows.values())))
        # What set-up made stays out of the collector, as in the service: a full
        # collection of it would hold up this one process standing in for N rigs, and
        # the time the labels waited for it would count as label delay.
        gc.freeze()
        cpu0, wall0 = time.process_time(), time.time()
        sent_at = {s: np.zeros(n) for s in sessions}
        sent = {s: 0 for s in sessions}
        # Students do not start within the same millisecond: starts spread over 1 s.
        start = {s: time.time() + 0.5 + k / len(sessions) for k, s in enumerate(sessions)}
        position = {s: 0 for s in sessions}
        while any(position[s] < n for s in sessions):
            now = time.time()
            for s in sessions:
                i = position[s]
                # A message leaves once its last sample has been measured, as on a rig.
                while i < n and start[s] + (min(i + BATCH, n) - 1) / 100.0 <= now:
                    part = rows[s][i:i + BATCH]
                    rig[s].send(s, np.ascontiguousarray(part, dtype="<f8").tobytes())
                    sent_at[s][i:i + BATCH] = time.time()
                    sent[s] += len(part)
                    i += len(part)
                position[s] = i
            time.sleep(max(0.0, 0.005 - (time.time() - now)))
        rig_cpu = (time.process_time() - cpu0) / (time.time() - wall0)
        end_due = max(start.values()) + n / 100.0
        behind = time.time() - end_due
        time.sleep(LOOKAHEAD_S + 1.0)
        delays, service_delays, segments = [], [], 0
        for s in sessions:
            t = rows[s][:, 1]
            for arrived, e in rig[s].events(s):
                if e["type"] != "segment":
                    continue
                segments += 1
                last = int(np.searchsorted(t, e["t_end"] - 1e-9)) - 1
                delays.append(arrived - sent_at[s][last])
                # The sample that readied the window: the first one past its last grid
                # point by the look-ahead (StreamingLabeller.ready_at).
                ready = int(np.searchsorted(t, t[0] + (e["end"] - 1) / 100.0 + LOOKAHEAD_S
                                            - 1e-9))
                service_delays.append(arrived - sent_at[s][min(ready, n - 1)])
        result = {"sent": sent, "delays": delays, "service_delays": service_delays,
                  "segments": segments,
                  "rig_behind_s": behind, "rig_cpu_per_s": rig_cpu,
                  "feedback_per_session_s": sum(len(rig[s].events(s, "feedback"))
                                                for s in sessions) / len(sessions)
                  / args.duration}
    finally:
        for one in rigs.values():
            one.close()
    with open(args.out, "w") as f:
        json.dump(result, f)


# -- the orchestration --------------------------------------------------------------------


def run(client, service, endpoint, library_id, n: int, duration: float,
        flood: bool = False) -> dict:
    answers = [client.post("/v1/sessions", json={
        "library_id": library_id, "tooth": TEETH[i % len(TEETH)], "student": f"bench-{i}",
        "lookahead_s": LOOKAHEAD_S}) for i in range(n)]
    refused = [r for r in answers if r.status_code == 503]  # admission (docs/live.md)
    assert all(r.status_code in (201, 503) for r in answers), answers[0].text
    started = [r.json() for r in answers if r.status_code == 201]
    sessions = [s["id"] for s in started]
    tokens = {s["id"]: s["token"] if s.get("sealing") else None for s in started}
    given = {s["id"]: [s["endpoints"][0], tokens[s["id"]]] for s in started}
    before = client.get("/v1/live").json()  # also resets lag_s
    # The service's processes: the instance and the labelling processes it started.
    pids = [service.pid, *(p["pid"] for p in before["processes"] if p["running"])]
    busy_before = before["busy"]
    attacker = None
    if flood:
        attacker = subprocess.Popen(
            [sys.executable, ATTACKER, "--endpoint", endpoint, "--messages", "400",
             "--size", str(256 * 1024), "--after", "3", "--hold", str(duration),
             *(f"--session={s}" for s in sessions[:8])], stdout=subprocess.PIPE, text=True)
    with tempfile.NamedTemporaryFile(suffix=".json") as out:
        rig = subprocess.Popen([sys.executable, __file__, "--rig", "--endpoint", endpoint,
                                "--sessions-json", json.dumps(given), "--duration",
                                str(duration), "--out", out.name])
        # The service's CPU while the rig streams (its start-up, generating the
        # recordings, is not the service's).
        time.sleep(2.0)
        cpu0, wall0 = [cpu_seconds(p) for p in pids], time.time()
        samples = []
        stop = threading.Event()

        def sample_cpu():
            while not stop.wait(5.0):
                samples.append(sum(cpu_seconds(p) for p in pids))

        sampler = threading.Thread(target=sample_cpu, daemon=True)
        sampler.start()
        rig.wait(timeout=duration + 300)
        stop.set()
        cpu1, wall1 = [cpu_seconds(p) for p in pids], time.time()
        result = json.load(open(out.name))
    attack = json.loads(attacker.communicate(timeout=120)[0]) if attacker else None
    after = client.get("/v1/live").json()
    busy_after = after["busy"]
    stored = {}
    for s in sessions:
        state = client.post(f"/v1/sessions/{s}/end").json()
        stored[s] = state["counts"]["stored"]
    sent = sum(result["sent"].values())
    delays = np.asarray(result["delays"])
    wall = wall1 - wall0
    return {
        "sessions": len(sessions), "sessions_refused": len(refused),
        "duration_s": duration, "sealed": any(tokens.values()),
        "flood": attack and {**attack, **{k: after["stats"][k] - before["stats"][k] for k in (
            "unsealed_messages", "unknown_session_messages", "unsent_messages")}},
        "samples_sent": sent, "samples_stored": sum(stored.values()),
        "samples_lost": sent - sum(stored.values()),
        "segment_events": result["segments"],
        "label_delay_p50_s": round(float(np.percentile(delays, 50)), 3),
        "label_delay_p99_s": round(float(np.percentile(delays, 99)), 3),
        "label_delay_max_s": round(float(delays.max()), 3),
        **{f"service_delay_p{q}_ms": round(float(np.percentile(result["service_delays"], q))
                                           * 1000, 1) for q in (50, 90, 99)},
        "target_p99_s": LOOKAHEAD_S + 0.1,
        "rig_behind_s": round(result["rig_behind_s"], 3),
        "rig_cpu_per_s": round(result["rig_cpu_per_s"], 2),
        "feedback_per_session_s": round(result["feedback_per_session_s"], 2),
        "processes": len(pids),
        "sessions_per_process": sorted(
            Counter(s["endpoints"][0] for s in started).values(), reverse=True),
        "service_cpu_per_s": round((sum(cpu1) - sum(cpu0)) / wall, 2),
        "process_cpu_per_s": [round((b - a) / wall, 2) for a, b in zip(cpu0, cpu1, strict=True)],
        "service_cpu_per_5s": np.round(np.diff(samples), 2).tolist(),
        "service_max_queue_lag_s": after["lag_s"],
        "service_busy_s_per_s": {k: round((busy_after[k] - busy_before[k]) / wall, 3)
                                 for k in busy_after},
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sessions", default="200", help="comma-separated N to run")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--flood", action="store_true",
                        help="sealed sessions (tokens) and a hostile peer")
    parser.add_argument("--max-sessions", type=int, default=100_000,
                        help="MDSSB_LIVE_MAX_SESSIONS; the default measures the live path "
                             "past the service's own cap, whose starts it refuses (503)")
    parser.add_argument("--processes", type=int, default=0,
                        help="MDSSB_LIVE_PROCESSES (0, the service's default: one per core)")
    parser.add_argument("--rig", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--sessions-json", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rig:
        rig_main(args)
        return
    port, zenoh_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    with tempfile.TemporaryDirectory() as folder:
        # Hundreds of sessions from one caller (docs/live.md).
        headers = {"Authorization": f"Bearer {BENCH_TOKENS.partition(':')[2]}"}
        with served(folder, port, zenoh_port=zenoh_port,
                    tokens=BENCH_TOKENS if args.flood else "",
                    env={"MDSSB_MAX_SESSIONS_PER_TEACHER": "100000",
                         "MDSSB_LIVE_MAX_SESSIONS": str(args.max_sessions),
                         "MDSSB_LIVE_PROCESSES": str(args.processes)}) as service, \
                httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=120,
                             headers=headers if args.flood else None) as client:
            library_id = build_library(client, 40)
            for n in (int(x) for x in args.sessions.split(",")):
                for flood in (False, True) if args.flood else (False,):
                    print(json.dumps(run(client, service.process, endpoint, library_id, n,
                                         args.duration, flood)), flush=True)

if __name__ == "__main__":
    main()
