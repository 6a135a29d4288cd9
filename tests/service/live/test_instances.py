"""Two `mdssb serve` instances on one PostgreSQL database (operations.md, "Several
instances"): jobs claimed once, each live session labelled by one instance, requests for
it forwarded there, and taken over once that instance is gone."""

from __future__ import annotations

import json
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import psycopg
import pytest
from mdssb_client import Client, StudentSession
from pydantic import ValidationError
from sqlalchemy import func, select
from support import fresh_postgres_database, kill_all, send_rows, start_service, wait_until

from mdssb import synthetic
from service.api import forwarding
from service.live import ownership
from service.live.transport import free_port
from service.settings import Settings
from service.store import queries
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.models import Job, Library
from service.store.states import SessionState
from service.tools.rig import Rig, rows_of


class ServiceProcess:
    """One `mdssb serve` process with its own HTTP and Zenoh ports on loopback."""

    def __init__(self, folder: Path, database_url: str, host: str = "127.0.0.1"):
        self.folder, self.database_url = folder, database_url
        self.port, self.zenoh_port = free_port(), free_port()
        # The address the other instance forwards to: given explicitly, and spelled
        # differently from the one the test uses, so that it is the one in use.
        self.advertise_url = f"http://{host}:{self.port}"
        self.base = f"http://127.0.0.1:{self.port}"
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.http = httpx.Client(base_url=self.base, timeout=30)
        self.process = None

    def start(self) -> None:
        with open(self.folder / "service.log", "a") as log:
            self.process = start_service(self.folder, self.port, workers=1,
                                         zenoh_port=self.zenoh_port,
                                         database_url=self.database_url, log=log,
                                         args=("--advertise-url", self.advertise_url))
        self.name = self.http.get("/v1/live").json()["instance"]

    def kill(self) -> None:
        if self.process is not None:
            kill_all(self.process)
            self.process = None


class Pair:
    def __init__(self, url: str, a: ServiceProcess, b: ServiceProcess):
        self.url, self.a, self.b = url, a, b
        self.engine = make_engine(url)
        self.sessions = make_sessionmaker(self.engine)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    with fresh_postgres_database() as url:
        a = ServiceProcess(tmp_path_factory.mktemp("instance-a"), url)
        b = ServiceProcess(tmp_path_factory.mktemp("instance-b"), url, host="localhost")
        try:
            # Both at once, as a deployment starts them: the first migrates the new
            # database, the other waits for it (service.store.migrate).
            with ThreadPoolExecutor(2) as pool:
                for started in [pool.submit(a.start), pool.submit(b.start)]:
                    started.result()
            p = Pair(url, a, b)
            # Through both at once, each an instance's share of the one database.
            experts = synthetic.library(12, seed=5)
            with ThreadPoolExecutor(2) as pool:
                ids = list(pool.map(
                    lambda k: (a, b)[k % 2].http.post(
                        "/v1/extractions", json=experts[k].to_dict()).json()["id"],
                    range(len(experts))))
            # Two jobs through each instance; each instance runs one job at a time.
            p.job_ids = [via.http.post("/v1/jobs", json={
                "params": {"n_bootstrap": 0}, "filter": {"ids": ids}}).json()["id"]
                for via in (a, b, a, b)]

            def finished():
                states = [a.http.get(f"/v1/jobs/{j}").json() for j in p.job_ids]
                done = all(s["status"] in ("succeeded", "failed") for s in states)
                return states if done else None

            p.jobs = wait_until(finished, "the four jobs", timeout=180)
            p.library_id = p.jobs[0]["library_id"]
            yield p
            p.engine.dispose()
        finally:
            for instance in (a, b):
                instance.kill()
                instance.http.close()


def windows_of(t, l_seg=100, fs=100.0) -> int:
    return (int(np.floor((t[-1] - t[0]) * fs + 1e-9)) + 1) // l_seg


def owner_of(pair: Pair, session_id: str) -> str | None:
    with transaction(pair.sessions, read_only=True) as db:
        return queries.get_live_session(db, session_id).instance


def start_session(instance: ServiceProcess, library_id: str, tooth: int) -> dict:
    r = instance.http.post("/v1/sessions", json={"library_id": library_id, "tooth": tooth,
                                                 "student": "student-instances"})
    assert r.status_code == 201, r.text
    return r.json()


def test_the_advertise_url_defaults_to_host_and_port_and_is_checked():
    assert Settings(host="127.0.0.1", port=8123).api_url == "http://127.0.0.1:8123"
    assert Settings(host="::1", port=8123).api_url == "http://[::1]:8123"
    assert Settings(advertise_url=" http://10.0.0.5:8000/ ").api_url == "http://10.0.0.5:8000"
    for bad in ("10.0.0.5:8000", "ftp://10.0.0.5", "http://", "http://h:port",
                "http://h:8000/?x=1"):
        with pytest.raises(ValidationError, match="advertise_url"):
            Settings(advertise_url=bad)


def test_jobs_through_either_instance_are_each_run_once(pair):
    assert [j["status"] for j in pair.jobs] == ["succeeded"] * 4, [j["error"] for j in pair.jobs]
    assert [j["attempts"] for j in pair.jobs] == [1] * 4
    with transaction(pair.sessions, read_only=True) as db:
        per_job = dict(db.execute(select(Library.job_id, func.count()).where(
            Library.job_id.in_(pair.job_ids)).group_by(Library.job_id)).all())
        claims = db.scalars(select(Job.claim).where(Job.id.in_(pair.job_ids))).all()
    assert per_job == {j: 1 for j in pair.job_ids}
    assert all(claims), claims
    # Both instances are registered, each with its own URL and Zenoh endpoint.
    with transaction(pair.sessions, read_only=True) as db:
        a, b = (queries.get_instance(db, i.name) for i in (pair.a, pair.b))
    assert (a.api_url, a.endpoints) == (pair.a.advertise_url, [pair.a.endpoint])
    assert (b.api_url, b.endpoints) == (pair.b.advertise_url, [pair.b.endpoint])


@pytest.mark.timeout(120)
def test_requests_through_the_other_instance_are_answered_by_the_owner(pair):
    a, b = pair.a, pair.b
    session = start_session(a, pair.library_id, tooth=21)
    sid = session["id"]
    assert session["endpoints"] == [a.endpoint] and owner_of(pair, sid) == a.name
    rows = rows_of(synthetic.extraction(21, seed=51, duration_s=8.0))
    rig = Rig(a.endpoint)
    try:
        rig.listen(sid)
        rig.stream(sid, rows, batch=10, speed=0)
        wait_until(lambda: a.http.get(f"/v1/sessions/{sid}").json()["counts"]["stored"]
                   == len(rows), "every row stored by A", timeout=30)
        time.sleep(0.5)  # what the rows made labellable is labelled
        before = a.http.get(f"/v1/sessions/{sid}").json()
        through_b = b.http.get(f"/v1/sessions/{sid}")
        after = a.http.get(f"/v1/sessions/{sid}").json()
        assert through_b.status_code == 200, through_b.text
        assert through_b.headers["content-type"] == "application/json"
        live_b = through_b.json()
        assert before["labels"] == after["labels"] and before["counts"] == after["counts"]
        for key in ("state", "last_seq", "counts", "labels", "endpoints"):
            assert live_b[key] == after[key], key
        assert live_b["endpoints"] == [a.endpoint] and live_b["last_seq"] == len(rows) - 1
        assert owner_of(pair, sid) == a.name  # forwarded, not taken over

        # A request that was forwarded once is never forwarded again (a loop otherwise).
        looped = b.http.get(f"/v1/sessions/{sid}",
                            headers={forwarding.FORWARDED_BY: "another-instance"})
        assert looped.status_code == 502 and "MDSSB_ADVERTISE_URL" in looped.json()["detail"]

        streamed = []
        with httpx.stream("GET", f"{b.base}/v1/sessions/{sid}/events", timeout=30) as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("text/event-stream")
            ended = b.http.post(f"/v1/sessions/{sid}/end")
            for line in r.iter_lines():
                if line.startswith("data:"):
                    streamed.append(json.loads(line[5:]))
        assert rig.wait_for(sid, "ended")
        published = [e for _, e in rig.events(sid)]
    finally:
        rig.close()
    assert ended.status_code == 200, ended.text
    final = ended.json()
    assert final["state"] == "ended" and final["endpoints"] == []
    assert final["counts"]["stored"] == len(rows)
    # A ended it (its rig heard so) and stored what it had; B answered with that.
    assert final["labels"] == a.http.get(f"/v1/sessions/{sid}").json()["labels"]
    assert final["labels"]["segment_labels"][:len(live_b["labels"]["segment_labels"])] \
        == live_b["labels"]["segment_labels"]
    assert [e for e in streamed if e["type"] != "feedback"] == published
    assert published[-1]["type"] == "ended"
    again = b.http.post(f"/v1/sessions/{sid}/end")
    assert again.status_code == 409 and again.headers["content-type"] == \
        "application/problem+json"


def test_a_session_from_before_instances_is_taken_over_by_the_first_to_need_it(pair):
    # A session made before instances were recorded has no owner: a dead one's.
    with transaction(pair.sessions) as db:
        row = queries.add_live_session(
            db, library_id=pair.library_id, tooth=11, group="incisor", student="old",
            lookahead_s=1.0, tooth_frame=None, token_hash=uuid.uuid4().hex, owner_hash=None,
            counts={}, instance=None)
        sid = row.id
    state = pair.b.http.get(f"/v1/sessions/{sid}").json()
    assert state["state"] == "active" and state["endpoints"] == [pair.b.endpoint]
    assert owner_of(pair, sid) == pair.b.name
    # And A, asked next, forwards to B rather than taking it too.
    assert pair.a.http.get(f"/v1/sessions/{sid}").json()["endpoints"] == [pair.b.endpoint]
    assert pair.a.http.post(f"/v1/sessions/{sid}/end").json()["state"] == "ended"
    assert owner_of(pair, sid) == pair.b.name


def _waiting_for_a_lock(url: str) -> bool:
    name = url.rsplit("/", 1)[1]
    with psycopg.connect(f"host=127.0.0.1 port=5432 user=postgres dbname={name}") as conn:
        return conn.execute("SELECT count(*) FROM pg_stat_activity WHERE datname = %s AND "
                            "wait_event_type = 'Lock'", (name,)).fetchone()[0] > 0


def test_of_two_instances_taking_a_session_over_only_one_does(pair):
    with transaction(pair.sessions) as db:
        sid = queries.add_live_session(
            db, library_id=pair.library_id, tooth=11, group="incisor", student="orphan",
            lookahead_s=1.0, tooth_frame=None, token_hash=uuid.uuid4().hex, owner_hash=None,
            counts={}, instance="gone:1:0000").id
    first, second = pair.sessions(), pair.sessions()
    won = {}
    try:
        assert queries.take_over_session(first, sid, "gone:1:0000", "taker-1")
        # The second waits for the first's row lock, then finds the owner changed.
        taker = threading.Thread(target=lambda: won.setdefault(
            "second", queries.take_over_session(second, sid, "gone:1:0000", "taker-2")))
        taker.start()
        wait_until(lambda: _waiting_for_a_lock(pair.url), "the second taker waiting",
                   timeout=10)
        first.commit()
        taker.join(timeout=10)
        second.commit()
    finally:
        first.close()
        second.close()
    assert won == {"second": False} and owner_of(pair, sid) == "taker-1"

    # Many at once: one winner each time.
    with transaction(pair.sessions) as db:
        ids = [queries.add_live_session(
            db, library_id=pair.library_id, tooth=11, group="incisor", student="orphan",
            lookahead_s=1.0, tooth_frame=None, token_hash=uuid.uuid4().hex, owner_hash=None,
            counts={}, instance=None).id for _ in range(5)]
    for sid in ids:
        start, results = threading.Barrier(4), []

        def take(i, sid=sid, start=start, results=results):
            with transaction(pair.sessions) as db:
                start.wait(timeout=10)
                results.append(queries.take_over_session(db, sid, None, f"taker-{i}"))

        takers = [threading.Thread(target=take, args=(i,)) for i in range(4)]
        for t in takers:
            t.start()
        for t in takers:
            t.join(timeout=20)
        assert sorted(results) == [False, False, False, True]
    # An ended session is never taken over.
    with transaction(pair.sessions) as db:
        queries.get_live_session(db, ids[0]).state = SessionState.ENDED
    with transaction(pair.sessions) as db:
        assert not queries.take_over_session(db, ids[0], owner_of(pair, ids[0]), "late")


@pytest.mark.timeout(180)
def test_after_its_instance_is_killed_a_session_moves_on_and_loses_nothing(pair):
    a, b = pair.a, pair.b
    e = synthetic.extraction(36, seed=52, duration_s=10.0)
    n = len(e.t)
    with Client(a.base) as via_a, Client(b.base, retries=3) as via_b:
        live = StudentSession(via_a, library_id=pair.library_id, tooth=36,
                              student="student-moved")
        live.start()
        try:
            assert live.endpoint == a.endpoint
            send_rows(live, e, 0, 600)
            wait_until(lambda: live.state().last_seq == 599, "A stored 600 rows", timeout=30)
            time.sleep(1.2)  # a storage pass (once a second) has run since
            send_rows(live, e, 600, 650)  # stored by A or not
            a.kill()
            killed = time.monotonic()
            send_rows(live, e, 650, 700)  # lost: nobody listens

            # Within the lease B cannot tell a dead A from a slow one, and says when to ask.
            r = b.http.get(f"/v1/sessions/{live.id}")
            assert r.status_code == 503, r.text
            assert 1 <= int(r.headers["retry-after"]) <= ownership.LEASE_S
            assert owner_of(pair, live.id) == a.name

            live.client = via_b  # the address in front of both now reaches B only
            resent = live.resume(timeout=60)
            took = time.monotonic() - killed
            assert live.endpoint == b.endpoint
            assert owner_of(pair, live.id) == b.name
            assert 50 < resent <= 100, resent  # from last_seq + 1 (599..649) up to 699
            send_rows(live, e, 700, n)
            wait_until(lambda: live.state().counts.stored == n, "every row stored by B",
                       timeout=30)
            final = live.end()
        finally:
            live.close()
        # Not before the lease of A's last heartbeat ran out: B never takes a session
        # from an instance it cannot tell from a slow one.
        assert took >= ownership.LEASE_S - ownership.HEARTBEAT_S - 0.5, took
        assert final.state == "ended" and final.last_seq == n - 1
        assert final.counts.stored == n and final.counts.segments == windows_of(e.t)
        extraction = via_b.promote_session(live.id, successful=True)
        samples = via_b.samples(extraction.id)
    np.testing.assert_array_equal(samples.t, e.t)  # each row once, none lost
    np.testing.assert_array_equal(samples.torque, e.torque)
