"""Faults during a class: the service killed, or its database stalled, under live sessions.

    .venv/bin/python benchmarks/bench_faults.py --fault kill --sessions 100 --duration 40
    .venv/bin/python benchmarks/bench_faults.py --fault kill-labeller --sessions 100
    .venv/bin/python benchmarks/bench_faults.py --fault stall --sessions 100 --duration 40
    .venv/bin/python benchmarks/bench_faults.py --fault stall --database postgresql

Starts `mdssb serve` with two labelling processes (SQLite in a temporary folder, or a
new database on the machine's PostgreSQL) and a library through a real job, starts
``--sessions`` sessions (half on each process), and a rig process (``--rig``, plain
eclipse-zenoh, one client session per endpoint the starts named) streams a synthetic
recording into each in real time, 5 samples a message, the starts spread over one
second. ``--fault-at`` seconds into the stream:

- ``kill``: SIGKILL to the service and its job processes, and a new `mdssb serve` on the
  same folder and ports; once it answers, the rig resumes every session as the SDK's
  `StudentSession.resume` does: it reads the session's ``resume_from`` over REST (the
  first row it has not taken in order) and sends again from there. The rig keeps
  sending in real time while the service is down, so what it sends then reaches nobody.
- ``kill-labeller``: SIGKILL to the labelling process the service started (docs/live.md,
  "Labelling processes"); the rig resumes the sessions it streamed there at once, as
  the SDK does when its link breaks: each one's state, read through the service, names
  its ``resume_from`` and where it is labelled now.
- ``stall``: the database answers nobody for ``--stall-s`` seconds: SQLite's write lock
  held by another process (readers go on, as in WAL mode they do), or, on PostgreSQL, an
  ACCESS EXCLUSIVE lock on the live tables and the instances (reads and writes wait).
  Rigs do nothing special.

Then every session is ended over REST. Reported: samples sent (each ``seq`` once) and
stored, lost (sent - stored), resent, the gaps the service reported, the downtime, and
how the labels each session stored agree with those of its stored recording labelled
in batch: a new `SessionCore` of the session given every stored row at once
(`SessionCore.restore`, in the pieces a live session's messages make) and ended, which
is what a session without a fault stores (the sessions equal in every window, and the
least agreement).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import TEETH, build_library, postgres_database, served  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service.live.bridge import new_core  # noqa: E402
from service.live.processes import shifted_endpoints  # noqa: E402
from service.live.transport import free_port  # noqa: E402
from service.live.wire import ROW_WIDTH, encode_rows  # noqa: E402
from service.store import queries  # noqa: E402
from service.store.engine import make_engine, make_sessionmaker, transaction  # noqa: E402
from service.tools.rig import Rig, rows_of  # noqa: E402

BATCH = 5
LIVE_TABLES = ("live_sessions", "live_session_chunks", "instances")


# -- the rig process ----------------------------------------------------------------------


def rig_main(args) -> None:
    """Stream every session in real time; on "resume" from stdin (or "resume ENDPOINT":
    the sessions streamed there), resend each from its ``resume_from``, to where it is
    labelled now, as `StudentSession.resume` does."""
    where = json.loads(args.sessions_json)  # session id -> the endpoint its start named
    sessions = list(where)
    recordings = [rows_of(synthetic.extraction(tooth, seed=300 + i, duration_s=args.duration))
                  for i, tooth in enumerate(TEETH)]
    rows = {s: recordings[i % len(recordings)] for i, s in enumerate(sessions)}
    n = len(recordings[0])
    asked: list[str] = []
    threading.Thread(target=lambda: [asked.append(line.strip()) for line in sys.stdin
                                     if line.startswith("resume")], daemon=True).start()
    api = httpx.Client(base_url=args.api, timeout=30)
    rigs = {endpoint: Rig(endpoint) for endpoint in set(where.values())}
    resent, resumed, resumed_in = 0, 0, None
    try:
        for s in sessions:
            rigs[where[s]].publisher(s)
        start = {s: time.time() + 0.5 + k / len(sessions) for k, s in enumerate(sessions)}
        position = dict.fromkeys(sessions, 0)
        while any(position[s] < n for s in sessions):
            if asked:
                _, _, endpoint = asked.pop(0).partition(" ")
                began = time.time()
                moved = [s for s in sessions if not endpoint or where[s] == endpoint]
                with ThreadPoolExecutor(8) as pool:
                    states = dict(zip(moved, pool.map(lambda s: state_of(api, s), moved),
                                      strict=True))
                for s in moved:
                    first, where[s] = states[s]
                    if where[s] not in rigs:
                        rigs[where[s]] = Rig(where[s])
                    # A client session reconnects by itself; wait until it has.
                    deadline = time.monotonic() + 30
                    while (not rigs[where[s]].publisher(s).matching_status.matching
                           and time.monotonic() < deadline):
                        time.sleep(0.01)
                    resent += max(position[s] - first, 0)
                    position[s] = min(position[s], first)
                resumed += len(moved)
                resumed_in = time.time() - began
            now = time.time()
            for s in sessions:
                i = position[s]
                while i < n and start[s] + (min(i + BATCH, n) - 1) / 100.0 <= now:
                    rigs[where[s]].send(s, encode_rows(rows[s][i:i + BATCH]))
                    i = min(i + BATCH, n)
                position[s] = i
            time.sleep(max(0.0, 0.005 - (time.time() - now)))
    finally:
        for rig in rigs.values():
            rig.close()
        api.close()
    print(json.dumps({"sent": n * len(sessions), "resent": resent,
                      "sessions_resumed": resumed,
                      "resume_s": resumed_in and round(resumed_in, 2)}), flush=True)


def state_of(api: httpx.Client, session_id: str) -> tuple[int, str]:
    """The session's ``resume_from`` and the endpoint it is labelled at now, waiting out
    503s (the service taking the session over)."""
    for _ in range(120):
        r = api.get(f"/v1/sessions/{session_id}")
        if r.status_code == 200:
            state = r.json()
            return state["resume_from"], state["endpoints"][0]
        time.sleep(float(r.headers.get("Retry-After", 0.5)))
    raise SystemExit(f"session {session_id}: no answer ({r.status_code} {r.text})")


# -- the faults ---------------------------------------------------------------------------


@contextmanager
def stalled(database_url: str | None, folder: str):
    """The service's database answering nobody (see the module's docstring)."""
    if database_url is None:
        db = sqlite3.connect(os.path.join(folder, "mdssb.db"), isolation_level=None)
        db.execute("BEGIN IMMEDIATE")
        try:
            yield
        finally:
            db.execute("ROLLBACK")
            db.close()
        return
    import psycopg

    with psycopg.connect(database_url.replace("+psycopg", "")) as db:
        db.execute(f"LOCK TABLE {', '.join(LIVE_TABLES)} IN ACCESS EXCLUSIVE MODE")
        yield
        db.rollback()


@contextmanager
def database(kind: str):
    """None for SQLite in the data folder, or the URL of a new PostgreSQL database."""
    if kind == "sqlite":
        yield None
        return
    with postgres_database(f"mdssb_faults_{os.getpid()}") as url:
        yield url


# -- the orchestration --------------------------------------------------------------------


def agreement(database_url: str, sessions: list[str]) -> list[float]:
    """Per session, the fraction of windows whose stored live label equals the label of
    its stored recording labelled in batch (see the module's docstring)."""
    engine = make_engine(database_url)
    out = []
    try:
        with transaction(make_sessionmaker(engine), read_only=True) as db:
            for session_id in sessions:
                row = queries.get_live_session(db, session_id)
                live = row.summary["labels"]["segment_labels"]
                core = new_core(db, row)
                core.restore(queries.live_session_rows(db, session_id, ROW_WIDTH), None, 0.0)
                core.end(0.0)
                batch = core.labels()["segment_labels"]
                out.append(float(np.mean(np.asarray(live) == np.asarray(batch)))
                           if len(live) == len(batch) and live else float(live == batch))
    finally:
        engine.dispose()
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--fault", choices=("kill", "kill-labeller", "stall"), default="kill")
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--fault-at", type=float, default=15.0)
    parser.add_argument("--stall-s", type=float, default=5.0)
    parser.add_argument("--database", choices=("sqlite", "postgresql"), default="sqlite")
    parser.add_argument("--rig", action="store_true", help=argparse.SUPPRESS)
    for hidden in ("--api", "--sessions-json"):
        parser.add_argument(hidden, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rig:
        rig_main(args)
        return
    port, zenoh_port = free_port(), free_port()
    base_url, front = f"http://127.0.0.1:{port}", f"tcp/127.0.0.1:{zenoh_port}"
    with tempfile.TemporaryDirectory() as folder, database(args.database) as url:
        # Two labelling processes (the default on this machine), whatever the machine.
        env = {"MDSSB_MAX_SESSIONS_PER_TEACHER": "100000", "MDSSB_LIVE_PROCESSES": "2",
               **({"MDSSB_DATABASE_URL": url} if url else {})}
        with served(folder, port, zenoh_port=zenoh_port, env=env) as service, \
                httpx.Client(base_url=base_url, timeout=120) as client:
            library_id = build_library(client, 40)
            started = [client.post("/v1/sessions", json={
                "library_id": library_id, "tooth": TEETH[i % len(TEETH)],
                "student": f"fault-{i}"}).json() for i in range(args.sessions)]
            sessions = [s["id"] for s in started]
            rig = subprocess.Popen(
                [sys.executable, __file__, "--rig", "--api", base_url, "--sessions-json",
                 json.dumps({s["id"]: s["endpoints"][0] for s in started}), "--duration",
                 str(args.duration)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            time.sleep(args.fault_at)
            began = time.monotonic()
            if args.fault == "kill":
                service.kill_and_restart()
                downtime = time.monotonic() - began
                rig.stdin.write("resume\n")
                rig.stdin.flush()
            elif args.fault == "kill-labeller":
                # Its rigs' links break: they resume as the SDK does, at once.
                (labeller,) = client.get("/v1/live").json()["processes"]
                os.kill(labeller["pid"], signal.SIGKILL)
                rig.stdin.write(f"resume {shifted_endpoints(front, 1)}\n")
                rig.stdin.flush()
                downtime = time.monotonic() - began
            else:
                with stalled(url, folder):
                    time.sleep(args.stall_s)
                downtime = time.monotonic() - began
            out, _ = rig.communicate(timeout=args.duration + 300)
            streamed = json.loads(out)
            time.sleep(3.0)  # the look-ahead and a storage pass
            counts = [client.post(f"/v1/sessions/{s}/end").json()["counts"] for s in sessions]
            agree = agreement(url or f"sqlite:///{folder}/mdssb.db", sessions)
    stored = sum(c["stored"] for c in counts)
    print(json.dumps({
        "fault": args.fault, "database": args.database, "sessions": args.sessions,
        "duration_s": args.duration, "fault_at_s": args.fault_at,
        "downtime_s": round(downtime, 2), **streamed,
        "samples_stored": stored, "samples_lost": streamed["sent"] - stored,
        "sessions_complete": sum(c["stored"] == streamed["sent"] // args.sessions
                                 for c in counts),
        "gaps_reported": sum(c["gaps"] for c in counts),
        "missing_reported": sum(c["missing"] for c in counts),
        "duplicates": sum(c["duplicates"] for c in counts),
        "labels_equal_to_batch": sum(a == 1.0 for a in agree),
        "labels_least_agreement": round(min(agree), 4)}))


if __name__ == "__main__":
    main()
