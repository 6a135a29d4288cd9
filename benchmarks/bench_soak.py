"""A day of classes in half an hour: the service under a class's rhythm, and what it keeps.

    .venv/bin/python benchmarks/bench_soak.py --minutes 30 --seats 200
    .venv/bin/python benchmarks/bench_soak.py --minutes 3 --seats 20

Starts `mdssb serve` (SQLite in a temporary folder, one job worker, Zenoh on a free
loopback port) and stores a library through a real job. Then, for ``--minutes``:

- a rig process (``--rig``, plain eclipse-zenoh) keeps ``--seats`` students busy: each
  starts a session over REST (a 503 of admission is waited out for its ``Retry-After``),
  streams a synthetic recording of 20 to 60 s in real time, 5 samples a message, ends
  the session over REST once its ``last_seq`` is the last sent (as `StudentSession.end`
  does), checks that it stored every sample sent, pauses 1 to 5 s and starts again;
- every 20 s an extraction is uploaded, and every 3 minutes a job fits a library of 12;
- 5 event-stream clients each open the events of a random active session for 5 to 20 s,
  then drop the connection;

and every minute the resident memory (RSS), threads and open files of the service's
processes (the instance and its labelling processes, together and each one's RSS), its
child processes and the database's size on disk are recorded. When the time is up the
sessions under way finish, the load stops, and one more record is taken 15 s later.

Reported: the records; RSS growth from the fifth minute (``--warm-up``) to the last
under load (target under 5%); threads and open files at the fifth minute, the last
minute and after the load (none left behind); and every session whose stored samples
differ from those sent (target: none).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import TEETH, build_library, served  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service.live.transport import free_port  # noqa: E402
from service.live.wire import encode_rows  # noqa: E402
from service.tools.rig import Rig, rows_of  # noqa: E402

BATCH = 5


# -- the rig process ----------------------------------------------------------------------


@dataclass
class Seat:
    """One student's place at a rig: waiting, starting, streaming or ending a session."""

    state: str = "wait"
    due: float = 0.0
    future: object = None
    session: str | None = None
    rig: object = None
    rows: np.ndarray | None = None
    started: float = 0.0
    position: int = 0


def rig_main(args) -> None:
    """Keep every seat busy until the deadline; write what each session stored."""
    random.seed(args.seed)
    recordings = [rows_of(synthetic.extraction(tooth, seed=200 + i, duration_s=60.0))
                  for i, tooth in enumerate(TEETH)]
    api = httpx.Client(base_url=args.api, timeout=60)
    pool = ThreadPoolExecutor(16)
    rigs: dict[str, Rig] = {}  # one Zenoh client session per labelling process
    report = {"sessions": 0, "samples_sent": 0, "samples_stored": 0, "refused": 0,
              "errors": [], "incomplete": []}

    def start(i: int):
        r = api.post("/v1/sessions", json={"library_id": args.library, "tooth":
                                           TEETH[i % len(TEETH)], "student": f"soak-{i}"})
        return r.status_code, r.json(), r.headers.get("Retry-After")

    def end(session_id: str, n: int):
        # As StudentSession.end does: the last rows may still be on their way; an end
        # takes in what has arrived, not what is in flight.
        deadline = time.monotonic() + 10
        while (api.get(f"/v1/sessions/{session_id}").json().get("last_seq") != n - 1
               and time.monotonic() < deadline):
            time.sleep(0.05)
        # And as the SDK does, a 503 (the owner did not answer in time) is asked again.
        give_up = time.monotonic() + 60
        while (r := api.post(f"/v1/sessions/{session_id}/end")).status_code == 503 \
                and time.monotonic() < give_up:
            time.sleep(float(r.headers.get("Retry-After", 1)))
        if r.status_code == 409:  # ended by an earlier attempt that was not answered
            r = api.get(f"/v1/sessions/{session_id}")
        return r.status_code, r.json()

    seats = [Seat(due=time.time() + random.uniform(0, 5)) for _ in range(args.seats)]
    try:
        while True:
            now = time.time()
            if now >= args.until and all(seat.state == "wait" for seat in seats):
                break
            for i, seat in enumerate(seats):
                if seat.state == "wait" and seat.due <= now < args.until:
                    seat.state, seat.future = "starting", pool.submit(start, i)
                elif seat.state == "starting" and seat.future.done():
                    status, body, retry_after = seat.future.result()
                    if status == 201:
                        recording = recordings[i % len(recordings)]
                        seat.rows = recording[:int(random.uniform(20, 60) * 100)]
                        seat.session, seat.position = body["id"], 0
                        seat.started, seat.state = time.time(), "streaming"
                        endpoint = body["endpoints"][0]  # its labelling process's
                        seat.rig = rigs.get(endpoint) or rigs.setdefault(endpoint,
                                                                         Rig(endpoint))
                        seat.rig.publisher(seat.session)
                    else:
                        if status == 503:  # admission: the instance is full
                            report["refused"] += 1
                        else:
                            report["errors"].append(f"start {status}: {body}")
                        seat.state = "wait"
                        seat.due = now + float(retry_after or 5)
                elif seat.state == "streaming":
                    n = len(seat.rows)
                    while (seat.position < n and seat.started
                           + (min(seat.position + BATCH, n) - 1) / 100.0 <= now):
                        part = seat.rows[seat.position:seat.position + BATCH]
                        seat.rig.send(seat.session, encode_rows(part))
                        seat.position += len(part)
                    if seat.position == n:
                        seat.state, seat.future = "ending", pool.submit(end, seat.session, n)
                elif seat.state == "ending" and seat.future.done():
                    status, body = seat.future.result()
                    stored = body.get("counts", {}).get("stored", 0) if status == 200 else 0
                    report["sessions"] += 1
                    report["samples_sent"] += len(seat.rows)
                    report["samples_stored"] += stored
                    if stored != len(seat.rows):
                        report["incomplete"].append([seat.session, len(seat.rows), stored,
                                                     status])
                    seat.rig.drop(seat.session)
                    seat.state, seat.due = "wait", now + random.uniform(1, 5)
            time.sleep(max(0.0, 0.005 - (time.time() - now)))
    finally:
        for rig in rigs.values():
            rig.close()
        pool.shutdown()
        api.close()
    with open(args.out, "w") as f:
        json.dump(report, f)


# -- what the service holds ---------------------------------------------------------------


def holdings(pids: list[int], folder: str) -> dict:
    """RSS (MB), threads and open files of the service's processes ``pids`` (the
    instance and its labelling processes) together, each one's RSS, the instance's
    child processes, and the size of the files in the data folder (MB)."""
    each = [dict(line.split(":", 1) for line in open(f"/proc/{pid}/status")) for pid in pids]
    children = 0
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    children += int(f.read().rsplit(")", 1)[1].split()[1]) == pids[0]
            except OSError:
                pass
    size = sum(os.path.getsize(os.path.join(folder, name)) for name in os.listdir(folder)
               if os.path.isfile(os.path.join(folder, name)))
    rss = [round(int(status["VmRSS"].split()[0]) / 1024, 1) for status in each]
    return {"rss_mb": round(sum(rss), 1), "rss_mb_each": rss,
            "threads": sum(int(status["Threads"]) for status in each),
            "open_files": sum(len(os.listdir(f"/proc/{pid}/fd")) for pid in pids),
            "children": children, "data_mb": round(size / 2**20, 1)}


# -- the rest of the class: uploads, jobs, event streams ----------------------------------


def uploads_and_jobs(client: httpx.Client, stop: threading.Event, counts: dict) -> None:
    ids, seed, next_job = [], 1000, time.monotonic() + 180
    while not stop.wait(20):
        extraction = synthetic.extraction(TEETH[seed % len(TEETH)], seed=seed, duration_s=20)
        seed += 1
        r = client.post("/v1/extractions", json=extraction.to_dict())
        counts["uploads"] += r.status_code == 201
        if r.status_code == 201:
            ids.append(r.json()["id"])
        if time.monotonic() >= next_job and len(ids) >= 12:
            next_job = time.monotonic() + 180
            job = client.post("/v1/jobs", json={"params": {"n_bootstrap": 0},
                                                "filter": {"ids": ids[-12:]}}).json()
            while not stop.wait(1):
                state = client.get(f"/v1/jobs/{job['id']}").json()["status"]
                if state in ("succeeded", "failed", "cancelled"):
                    counts[f"jobs_{state}"] = counts.get(f"jobs_{state}", 0) + 1
                    break


def watcher(base_url: str, stop: threading.Event, counts: dict, seed: int) -> None:
    chooser = random.Random(seed)
    with httpx.Client(base_url=base_url, timeout=httpx.Timeout(30, read=5)) as client:
        while not stop.is_set():
            items = client.get("/v1/sessions", params={"state": "active",
                                                       "limit": 100}).json()["items"]
            if not items:
                stop.wait(1)
                continue
            until = time.monotonic() + chooser.uniform(5, 20)
            try:
                with client.stream("GET", f"/v1/sessions/{chooser.choice(items)['id']}/events"
                                   ) as r:
                    counts["streams"] += 1
                    for _ in r.iter_lines():
                        if time.monotonic() >= until or stop.is_set():
                            break
            except httpx.HTTPError:  # a read timeout between events, or the session ended
                pass


def growth(records: list[dict], warm_up: float, minutes: float) -> dict:
    # Minutes past the last are the seats' last sessions ending, no longer the load.
    under_load = [r for r in records if not r.get("after_load") and r["minute"] <= minutes]
    warm = next((r for r in under_load if r["minute"] >= warm_up), under_load[0])
    last, after = under_load[-1], records[-1]
    return {"rss_growth_after_warm_up_pct": round(100 * (last["rss_mb"] - warm["rss_mb"])
                                                  / warm["rss_mb"], 2),
            "rss_max_mb": max(r["rss_mb"] for r in records),
            "threads": [warm["threads"], last["threads"], after["threads"]],
            "open_files": [warm["open_files"], last["open_files"], after["open_files"]],
            "data_mb_per_minute": round((last["data_mb"] - warm["data_mb"])
                                        / max(last["minute"] - warm["minute"], 1), 1)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--seats", type=int, default=200,
                        help="students at rigs at once: 80%% of MDSSB_LIVE_MAX_SESSIONS")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warm-up", type=float, default=5.0,
                        help="minutes after which RSS growth is measured")
    parser.add_argument("--processes", type=int, default=0,
                        help="MDSSB_LIVE_PROCESSES (0, the service's default: one per core)")
    parser.add_argument("--rig", action="store_true", help=argparse.SUPPRESS)
    for hidden in ("--api", "--library", "--out"):
        parser.add_argument(hidden, help=argparse.SUPPRESS)
    parser.add_argument("--until", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rig:
        rig_main(args)
        return
    port, zenoh_port = free_port(), free_port()
    base_url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as folder:
        with served(folder, port, zenoh_port=zenoh_port,
                    env={"MDSSB_MAX_SESSIONS_PER_TEACHER": "100000",
                         "MDSSB_LIVE_PROCESSES": str(args.processes)}) as service, \
                httpx.Client(base_url=base_url, timeout=120) as client:
            library_id = build_library(client, 40)
            processes = client.get("/v1/live").json()["processes"]
            pids = [service.process.pid, *(p["pid"] for p in processes)]
            started = time.time()
            records = [{"minute": 0, **holdings(pids, folder)}]
            stop, counts = threading.Event(), {"uploads": 0, "streams": 0}
            threads = [threading.Thread(target=uploads_and_jobs, args=(client, stop, counts))]
            threads += [threading.Thread(target=watcher, args=(base_url, stop, counts, k))
                        for k in range(5)]
            for thread in threads:
                thread.start()
            with tempfile.NamedTemporaryFile(suffix=".json") as out:
                rig = subprocess.Popen([
                    sys.executable, __file__, "--rig", "--api", base_url, "--library",
                    library_id, "--seats", str(args.seats), "--seed", str(args.seed),
                    "--until", str(started + args.minutes * 60), "--out", out.name])
                while rig.poll() is None:
                    time.sleep(1)
                    minute = int((time.time() - started) // 60)
                    if minute > records[-1]["minute"]:
                        records.append({"minute": minute, **holdings(pids, folder)})
                        print(json.dumps(records[-1]), file=sys.stderr, flush=True)
                stop.set()
                for thread in threads:
                    thread.join(timeout=60)
                report = json.load(open(out.name))
            time.sleep(15)
            # A request after the load: the request threads idle for 10 s are let go
            # when the next one comes (anyio's pool), not by themselves.
            active = client.get("/v1/sessions", params={"state": "active"}).json()["total"]
            for process in processes:
                httpx.get(f"{process['url']}/v1/live", timeout=30)
            records.append({"minute": round((time.time() - started) / 60, 1),
                            "after_load": True, **holdings(pids, folder)})
    print(json.dumps({"minutes": args.minutes, "seats": args.seats, **report,
                      "incomplete_sessions": len(report["incomplete"]), **counts,
                      "active_sessions_after": active,
                      **growth(records, args.warm_up, args.minutes), "records": records}))


if __name__ == "__main__":
    main()
