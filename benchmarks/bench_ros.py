"""ROS 2: a ten-minute bag imported, and the label delay of sessions fed by ROS topics.

    .venv/bin/python benchmarks/bench_ros.py
    .venv/bin/python benchmarks/bench_ros.py --minutes 10 --sessions 1,5 --duration 60

Import: a bag of ``--minutes`` of a 100 Hz PoseStamped and a 1 kHz WrenchStamped (the
messages serialised by rosbags from a synthetic extraction, written by rosbags' Writer
in MCAP and in SQLite storage) is read as the service reads an upload
(`service.ingest.rosbag_reader.read_bag`; best and median of three), and the MCAP file
is sent to a real `mdssb serve` as ``application/x-mcap`` (request to 201 answer,
stored), and each bag folder is imported with `mdssb import` (its run, in this
process: read, checked, its samples uploaded and stored). Target: under 2 s for ten
minutes.

Live: for each N of ``--sessions``, N sessions are started with ROS keys (one namespace
each) and N rig processes (tests/service/rig.py ``--ros``: plain eclipse-zenoh, one put
per message on each topic's key, as Zenoh's ROS 2 bridge does) stream a recording in
real time for ``--duration`` seconds. Reported: poses sent and samples stored, and the
label delay (from the window's last pose leaving the rig to its segment event
arriving; the look-ahead of 1 s is part of it by design) as p50/p99/max. Target: p99
within the look-ahead + 100 ms.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import build_library, serve  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service import cli  # noqa: E402
from service.ingest.rosbag_reader import read_bag  # noqa: E402
from service.live.transport import free_port  # noqa: E402
from service.tools import importer  # noqa: E402
from service.tools.rig import ros_messages  # noqa: E402

RIG = Path(__file__).resolve().parents[1] / "tests" / "service" / "rig.py"
LOOKAHEAD_S = 1.0
POSE, WRENCH = "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/WrenchStamped"


def write_bag(path: Path, messages: dict, storage: StoragePlugin) -> Path:
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=9, storage_plugin=storage) as writer:
        topics = {"pose": writer.add_connection("/lbr/state/pose", POSE, typestore=store),
                  "wrench": writer.add_connection("/ft/wrench", WRENCH, typestore=store)}
        for ns, kind, payload in sorted((ns, kind, p) for kind, items in messages.items()
                                        for ns, p in items):
            writer.write(topics[kind], ns, payload)
    return path


def timed(call, repeats: int = 3) -> tuple[float, float]:
    seconds = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        seconds.append(time.perf_counter() - started)
    return min(seconds), float(np.median(seconds))


def bench_import(folder: Path, minutes: float, base: str) -> None:
    e = synthetic.extraction(36, seed=1, duration_s=60.0 * minutes)
    started = time.perf_counter()
    messages = ros_messages(e, wrench_hz=1000.0)
    bags = {"mcap": write_bag(folder / "mcap", messages, StoragePlugin.MCAP),
            "sqlite3": write_bag(folder / "sqlite3", messages, StoragePlugin.SQLITE3)}
    n = sum(map(len, messages.values()))
    print(f"import: {minutes:g} min, {len(messages['pose'])} poses + "
          f"{len(messages['wrench'])} wrench samples ({n} messages), written in "
          f"{time.perf_counter() - started:.1f} s; "
          f"mcap {sum(f.stat().st_size for f in bags['mcap'].iterdir()) / 1e6:.0f} MB, "
          f"sqlite3 {sum(f.stat().st_size for f in bags['sqlite3'].iterdir()) / 1e6:.0f} MB")
    mcap_file = bags["mcap"] / "mcap.mcap"
    for name, path in (("bag folder, MCAP", bags["mcap"]), (".mcap file", mcap_file),
                       ("bag folder, SQLite", bags["sqlite3"])):
        best, median = timed(lambda p=path: read_bag(p))
        print(f"  read_bag, {name:<18}: best {best:.2f} s, median {median:.2f} s")
    body = mcap_file.read_bytes()
    params = {"tooth": 36, "operator": "bench", "operator_level": "expert",
              "successful": "true"}

    def upload():
        r = httpx.post(f"{base}/v1/extractions", params=params, content=body, timeout=120,
                       headers={"content-type": "application/x-mcap"})
        assert r.status_code == 201, r.text
        assert r.json()["n_samples"] == len(e.t)

    best, median = timed(upload)
    print(f"  POST /v1/extractions, application/x-mcap, {len(body) / 1e6:.0f} MB over "
          f"loopback, stored: best {best:.2f} s, median {median:.2f} s")
    for name in ("mcap", "sqlite3"):
        (folder / "metadata.csv").write_text(
            "file,tooth,operator,operator_level,successful\n"
            f"{name},36,bench-import-{name},expert,true\n")
        args = cli.build_parser().parse_args(["import", str(folder), "--url", base])

        def run_import(name=name, args=args):
            with contextlib.redirect_stdout(io.StringIO()):
                assert importer.run(args) == 0
            # Deleted again, so that the next run stores it anew.
            for e in httpx.get(f"{base}/v1/extractions",
                               params={"operator": f"bench-import-{name}"}).json()["items"]:
                httpx.delete(f"{base}/v1/extractions/{e['id']}")

        best, median = timed(run_import)
        print(f"  mdssb import of the bag folder, {name:<7}: read, checked, uploaded and "
              f"stored: best {best:.2f} s, median {median:.2f} s")


def label_delays(result: dict) -> list[float]:
    """Per window, from its last pose leaving the rig to its label arriving; the last
    windows, labelled at the end without a look-ahead, are left out."""
    t, sent = np.asarray(result["t"]), np.asarray(result["sent"])
    delays = []
    for arrived, e in result["labels"]:
        if e["type"] != "segment":
            continue
        last = int(np.searchsorted(t, e["t_end"] - 1e-9)) - 1
        trigger = int(np.searchsorted(t, e["t_end"] - 0.01 + LOOKAHEAD_S - 1e-9))
        if trigger < len(t):
            delays.append(arrived - sent[last])
    return delays


def bench_live(base: str, endpoint: str, library_id: str, n: int, duration: float,
               folder: Path) -> None:
    sessions = []
    for k in range(n):
        ros = {"pose_key": f"bench-rig-{k}/lbr/state/pose",
               "wrench_key": f"bench-rig-{k}/ft/wrench"}
        r = httpx.post(f"{base}/v1/sessions", json={
            "library_id": library_id, "tooth": 36, "student": f"bench-{k}", "ros": ros,
            "lookahead_s": LOOKAHEAD_S})
        assert r.status_code == 201, r.text
        sessions.append((r.json()["id"], ros))
    rigs = []
    for k, (session_id, ros) in enumerate(sessions):
        out = folder / f"rig-{n}-{k}.json"
        rigs.append((out, subprocess.Popen([
            sys.executable, str(RIG), "--endpoint", endpoint, "--session", session_id,
            "--tooth", "36", "--seed", str(100 + k), "--duration", str(duration),
            "--speed", "1", "--ros", f"{ros['pose_key']},{ros['wrench_key']}",
            "--end-url", f"{base}/v1/sessions/{session_id}/end", "--linger", "2",
            "--out", str(out)])))
    for _, process in rigs:
        process.wait(timeout=duration + 180)
    delays, sent, stored = [], 0, 0
    for (session_id, _), (out, _) in zip(sessions, rigs, strict=True):
        result = json.loads(out.read_text())[session_id]
        delays += label_delays(result)
        sent += len(result["sent"])
        stored += httpx.get(f"{base}/v1/sessions/{session_id}").json()["counts"]["stored"]
    d = np.asarray(delays)
    print(f"  {n:>3} ROS-fed sessions, {duration:g} s: poses sent {sent}, samples stored "
          f"{stored} (lost {sent - stored}); label delay p50 {np.percentile(d, 50):.3f} s, "
          f"p99 {np.percentile(d, 99):.3f} s, max {d.max():.3f} s over {len(d)} windows "
          f"(target p99 <= {LOOKAHEAD_S + 0.1:.1f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--sessions", default="1,5")
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="mdssb-bench-ros-") as tmp:
        folder = Path(tmp)
        port, zenoh_port = free_port(), free_port()
        service = serve(str(folder / "service"), port, zenoh_port=zenoh_port)
        base = f"http://127.0.0.1:{port}"
        try:
            bench_import(folder, args.minutes, base)
            with httpx.Client(base_url=base, timeout=120) as client:
                library_id = build_library(client, 40, seed=3)
            print(f"live: library of 40 extractions; rigs in processes of their own, "
                  f"Zenoh on tcp/127.0.0.1:{zenoh_port}")
            for n in (int(x) for x in args.sessions.split(",")):
                bench_live(base, f"tcp/127.0.0.1:{zenoh_port}", library_id, n,
                           args.duration, folder)
        finally:
            os.killpg(service.pid, signal.SIGTERM)
            service.wait(timeout=30)


if __name__ == "__main__":
    main()
