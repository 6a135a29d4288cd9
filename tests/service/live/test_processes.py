"""Labelling processes (docs/live.md, "Labelling processes"): one `mdssb serve` with
``--live-processes 2`` on a SQLite file places its sessions on itself and on the
process it started, answers every request for them, replaces a labelling process that
is killed (its sessions move on and lose nothing), and takes its processes with it
however it ends."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from mdssb_client import Client, StudentSession
from support import expert_library_over_http, send_rows, start_service, wait_until

from mdssb import synthetic
from service.live import ownership
from service.live.bridge import new_core
from service.live.processes import (
    PLACED_S,
    LabellingProcesses,
    process_environment,
    shifted_endpoints,
)
from service.live.transport import free_port
from service.live.wire import ROW_WIDTH
from service.settings import Settings
from service.store import queries
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.tools.rig import Rig, rows_of


class Served:
    """`mdssb serve --live-processes 2` on loopback, with its own SQLite file."""

    def __init__(self, folder: Path):
        self.folder, self.port, self.zenoh_port = folder, free_port(), free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.http = httpx.Client(base_url=self.base, timeout=30)

    def start(self) -> None:
        with open(self.folder / "service.log", "a") as log:
            self.process = start_service(self.folder, self.port, workers=1,
                                         zenoh_port=self.zenoh_port, log=log,
                                         args=("--live-processes", "2"))
        self.name = self.http.get("/v1/live").json()["instance"]
        self.engine = make_engine(f"sqlite:///{self.folder / 'mdssb.db'}")
        self.db = make_sessionmaker(self.engine)

    def labeller(self) -> dict:
        """The labelling process, once its instance is registered and answers."""
        def ready():
            (child,) = self.http.get("/v1/live").json()["processes"]
            return child if child["ready"] and self.owner_alive(child["instance"]) else None
        return wait_until(ready, "the labelling process", timeout=60)

    def owner_alive(self, name: str) -> bool:
        with transaction(self.db, read_only=True) as db:
            return bool(ownership.live_instances(db, [name]))

    def owner(self, session_id: str) -> str:
        with transaction(self.db, read_only=True) as db:
            return queries.get_live_session(db, session_id).instance

    def rows_stored(self, session_id: str) -> int:
        with transaction(self.db, read_only=True) as db:
            return len(queries.live_session_rows(db, session_id, ROW_WIDTH))

    def batch_labels(self, session_id: str) -> list[int]:
        """The session's stored recording labelled at once by a new core."""
        with transaction(self.db, read_only=True) as db:
            row = queries.get_live_session(db, session_id)
            core = new_core(db, row)
            core.restore(queries.live_session_rows(db, session_id, ROW_WIDTH), None, 0.0)
            core.end(0.0)
            return core.labels()["segment_labels"]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    service = Served(tmp_path_factory.mktemp("processes"))
    service.start()
    try:
        service.library_id = expert_library_over_http(service.http)
        yield service
    finally:
        os.killpg(service.process.pid, signal.SIGKILL)
        service.process.wait(timeout=10)
        service.http.close()
        service.engine.dispose()


def _start(served: Served, tooth: int, **extra) -> dict:
    r = served.http.post("/v1/sessions", json={"library_id": served.library_id,
                                               "tooth": tooth, "student": "s", **extra})
    assert r.status_code == 201, r.text
    return r.json()


def test_endpoints_and_environment_of_a_labelling_process():
    assert shifted_endpoints("tcp/10.0.0.5:7447", 1) == "tcp/10.0.0.5:7448"
    assert shifted_endpoints("tcp/[::1]:7447#iface=lo, tls/h:7450", 2) == \
        "tcp/[::1]:7449#iface=lo,tls/h:7452"
    assert shifted_endpoints("tcp/127.0.0.1:0", 3) == "tcp/127.0.0.1:0"
    settings = Settings(port=8000, advertise_url="http://10.0.0.5:8000", workers=3,
                        zenoh_listen="tcp/10.0.0.5:7447", live_processes=3,
                        tokens="admin:secret", session_idle_s=42)
    env = process_environment(settings, 2, "front/2-abc", 9123)
    assert env["MDSSB_PORT"] == "9123" and env["MDSSB_ADVERTISE_URL"] == "http://10.0.0.5:9123"
    assert env["MDSSB_ZENOH_LISTEN"] == "tcp/10.0.0.5:7449"
    assert (env["MDSSB_WORKERS"], env["MDSSB_LIVE_PROCESSES"]) == ("0", "1")
    assert env["MDSSB_INSTANCE_NAME"] == "front/2-abc"
    # Everything else is the instance's own, read back as the same settings.
    read = Settings.model_validate({k.removeprefix("MDSSB_").lower(): v
                                    for k, v in env.items() if k.startswith("MDSSB_")})
    assert (read.tokens, read.session_idle_s, read.url) == \
        (settings.tokens, 42.0, settings.url)
    assert read.labelling_processes == 1 and Settings(live_processes=0).labelling_processes \
        == min(len(os.sched_getaffinity(0)), 64)
    # The advertise URL of a process is plain HTTP on the instance's host: a proxy's
    # scheme and path in front of the instance are not the process's.
    behind = Settings(advertise_url="https://mdssb.lab.example/api", live_processes=2)
    assert process_environment(behind, 1, "n", 9001)["MDSSB_ADVERTISE_URL"] == \
        "http://mdssb.lab.example:9001"


def test_starts_at_the_same_moment_are_ranked_one_at_a_time():
    processes = LabellingProcesses(Settings(live_processes=3), None, "front")
    # The fewest sessions first, the instance among equals first, and each start ranked
    # counts for its process until its session is committed.
    assert processes.rank({}, ["front", "a", "b"]) == ["front", "a", "b"]
    assert processes.rank({}, ["front", "a", "b"])[0] == "a"
    assert processes.rank({}, ["front", "a", "b"])[0] == "b"
    assert processes.rank({"front": 2}, ["front", "a", "b"]) == ["a", "b", "front"]
    processes.placed("b")  # a's refused it: the next one took it
    assert processes.rank({"front": 2}, ["front", "a", "b"])[0] == "a"


@pytest.mark.timeout(120)
def test_sessions_are_spread_over_the_processes_and_answered_through_the_instance(served):
    child = served.labeller()
    # The fewest sessions first, the instance itself among equals first ...
    starts = [_start(served, 11)]
    assert served.owner(starts[0]["id"]) == served.name
    starts.append(_start(served, 21))
    there = starts[1]
    assert served.owner(there["id"]) == child["instance"]
    assert there["endpoints"] != [served.endpoint] and len(there["endpoints"]) == 1
    # ... and a class starting at once is spread before its sessions are committed.
    with ThreadPoolExecutor(6) as pool:
        starts += list(pool.map(lambda tooth: _start(served, tooth), (36, 46, 13, 33, 24, 45)))
    owners = Counter(served.owner(s["id"]) for s in starts)
    assert set(owners) == {served.name, child["instance"]}, owners
    assert min(owners.values()) >= 3, owners
    # A start repeated with its Idempotency-Key is the same session, where it is.
    key = {"Idempotency-Key": "start-of-rig-7"}
    body = {"library_id": served.library_id, "tooth": 16, "student": "s"}
    first, again = (served.http.post("/v1/sessions", json=body, headers=key)
                    for _ in range(2))
    assert first.status_code == again.status_code == 201, again.text
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json()["id"] == first.json()["id"]
    assert again.json()["endpoints"] == first.json()["endpoints"]
    starts.append(first.json())
    # A session fed from ROS 2 keys stays where the lab's bridge connects.
    ros = _start(served, 31, ros={"pose_key": "rig7/pose", "wrench_key": "rig7/wrench"})
    assert served.owner(ros["id"]) == served.name

    e = synthetic.extraction(21, seed=61, duration_s=8.0)
    rows = rows_of(e)
    # A rig that streams to a fixed endpoint, the instance's, is told where to go.
    astray = Rig(served.endpoint)
    try:
        astray.listen(there["id"])
        astray.stream(there["id"], rows[:50], batch=10, speed=0)
        assert astray.wait_for(there["id"], "rejected")
        told = next(ev for _, ev in astray.events(there["id"]) if ev["type"] == "rejected")
        assert there["endpoints"][0] in told["reasons"][0], told
    finally:
        astray.close()
    rig = Rig(there["endpoints"][0])  # the labelling process's own router
    try:
        rig.listen(there["id"])
        rig.stream(there["id"], rows, batch=10, speed=0)
        wait_until(lambda: served.http.get(f"/v1/sessions/{there['id']}").json()
                   ["counts"]["stored"] == len(rows), "every row stored", timeout=30)
        # The class at a glance, through the instance: the other process's sessions too.
        listed = served.http.get("/v1/sessions", params={"state": "active"}).json()["items"]
        glances = {item["id"]: item["glance"] for item in listed}
        assert all(glances[s["id"]] is not None for s in [*starts, ros]), glances
        state = served.http.get(f"/v1/sessions/{there['id']}").json()
        assert glances[there["id"]]["segments"] == state["counts"]["segments"] > 0
        ended = served.http.post(f"/v1/sessions/{there['id']}/end")
        assert ended.status_code == 200, ended.text
        assert rig.wait_for(there["id"], "ended")
    finally:
        rig.close()
    final = ended.json()
    assert final["state"] == "ended" and final["last_seq"] == len(rows) - 1
    # Labelled by the labelling process as the recording is labelled in batch.
    assert len(final["labels"]["segment_labels"]) == len(rows) // 100
    assert final["labels"]["segment_labels"] == served.batch_labels(there["id"])
    for s in [*starts[:1], *starts[2:], ros]:
        assert served.http.post(f"/v1/sessions/{s['id']}/end").status_code == 200


@pytest.mark.timeout(180)
def test_a_killed_labelling_process_is_replaced_and_its_session_loses_nothing(served):
    child = served.labeller()
    e = synthetic.extraction(36, seed=62, duration_s=10.0)
    n = len(e.t)
    with Client(served.base, retries=5) as client:
        live = StudentSession(client, library_id=served.library_id, tooth=36, student="k")
        # Neither has a session, and no start was placed for a while: the instance takes
        # the first, the labelling process the next.
        time.sleep(PLACED_S)
        first = _start(served, 11)
        live.start()
        try:
            assert served.owner(live.id) == child["instance"]
            assert live.endpoint != served.endpoint
            send_rows(live, e, 0, 600)
            # Written to the database by a storage pass, not only taken in.
            wait_until(lambda: served.rows_stored(live.id) == 600, "600 rows written",
                       timeout=30)
            os.kill(child["pid"], signal.SIGKILL)
            send_rows(live, e, 600, 650)  # sent into a link that is breaking: resent below
            killed = time.monotonic()
            resent = live.resume(timeout=60)
            took = time.monotonic() - killed
            assert served.owner(live.id) == served.name
            assert live.endpoint == served.endpoint
            assert 0 < resent <= 50, resent
            send_rows(live, e, 650, n)
            wait_until(lambda: live.state().counts.stored == n, "every row stored",
                       timeout=30)
            final = live.end()
        finally:
            live.close()
    # Its instance saw it die and deleted its row: no lease to wait out (the lease
    # would have meant at least its length less a heartbeat).
    assert took < ownership.LEASE_S - ownership.HEARTBEAT_S, took
    assert final.state == "ended" and final.last_seq == n - 1
    assert final.counts.gaps == 0
    # The labels of the session moved on are those of its recording labelled in batch.
    assert len(final.labels["segment_labels"]) == n // 100
    assert final.labels["segment_labels"] == served.batch_labels(live.id)
    again = wait_until(lambda: (lambda c: c if c["ready"] and c["restarts"] == 1
                                and served.owner_alive(c["instance"]) else None)(
        served.http.get("/v1/live").json()["processes"][0]), "a new labelling process")
    assert again["pid"] != child["pid"] and again["instance"] != child["instance"]
    assert served.http.post(f"/v1/sessions/{first['id']}/end").status_code == 200


@pytest.mark.timeout(120)
def test_the_labelling_processes_end_with_their_instance(tmp_path):
    served = Served(tmp_path)
    served.start()
    try:
        child = served.labeller()
        os.kill(served.process.pid, signal.SIGKILL)  # the instance alone, not its group
        served.process.wait(timeout=10)
        wait_until(lambda: not _running(child["pid"]), "the labelling process to end",
                   timeout=30)
        # Stopped cleanly: it deleted its row (a killed one's would stay for the lease).
        assert not served.owner_alive(child["instance"])
    finally:
        if served.process.poll() is None:
            served.process.kill()
        served.http.close()
        served.engine.dispose()


def _running(pid: int) -> bool:
    try:
        return subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True,
                              text=True).stdout.strip() not in ("", "Z")
    except OSError:
        return False
