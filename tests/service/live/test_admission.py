"""Admission instead of loss: an instance refuses new sessions past what it can label, and
the sessions it has keep every sample that reached it, ends included."""

from __future__ import annotations

import time

import pytest
from support import expert_library, wait_until

from mdssb import synthetic
from service.live.bridge import FULL_LAG_S, MEASURED_FROM
from service.live.timing import Load
from service.live.wire import encode_rows, session_key
from service.tools.rig import rows_of


def _start(client, library_id: str, student: str) -> str:
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                          "student": student})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _refused(r, field: str) -> None:
    assert r.status_code == 503, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert int(r.headers["Retry-After"]) >= 1
    assert [e["field"] for e in r.json()["errors"]] == [field]


def _active(client) -> int:
    return client.get("/v1/live").json()["active_sessions"]


def test_a_start_past_the_instances_cap_is_503_and_stores_nothing(client, monkeypatch):
    library_id = expert_library(client, n=8, seed=21)
    bridge = client.app.state.live
    monkeypatch.setattr(bridge.settings, "live_max_sessions", _active(client) + 2)
    first = [_start(client, library_id, f"student-cap-{i}") for i in range(2)]
    before = client.get("/v1/sessions", params={"limit": 1}).json()["total"]
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                          "student": "student-cap-x"})
    _refused(r, "live_max_sessions")
    assert "MDSSB_LIVE_MAX_SESSIONS" in r.json()["detail"]
    assert client.get("/v1/sessions", params={"limit": 1}).json()["total"] == before
    assert client.get("/v1/live").json()["load"]["full"] is True
    assert client.post(f"/v1/sessions/{first[0]}/end").status_code == 200
    third = _start(client, library_id, "student-cap-y")  # a slot freed by the end
    for session_id in (first[1], third):
        assert client.post(f"/v1/sessions/{session_id}/end").status_code == 200


@pytest.mark.alone  # it loads the machine on purpose: alone, after the others
def test_an_overloaded_instance_refuses_starts_and_ends_keep_every_sample(client):
    # The samples of MEASURED_FROM sessions reach the service at once, far faster than
    # real time: the work thread is behind by seconds. A start is refused meanwhile, and
    # each session ended at once, the last to arrive first, still stores every sample
    # that had arrived.
    library_id = expert_library(client, n=8, seed=22)
    bridge = client.app.state.live
    sessions = [_start(client, library_id, f"student-load-{i}") for i in range(MEASURED_FROM + 1)]
    rows = rows_of(synthetic.extraction(11, seed=5, duration_s=120.0))  # 2,400 messages each
    payloads = [encode_rows(rows[lo:lo + 5]) for lo in range(0, len(rows), 5)]
    arrived = time.monotonic()
    for session_id in sessions:
        key = session_key(session_id, "samples")
        for payload in payloads:
            bridge.transport.inbox.put((key, payload, arrived))

    def end(session_id):
        ended = client.post(f"/v1/sessions/{session_id}/end")
        assert ended.status_code == 200, ended.text
        counts = ended.json()["counts"]
        assert counts["stored"] == len(rows), (session_id, counts)
        assert counts["received"] == len(rows) and counts["rejected"] == 0
        assert ended.json()["last_seq"] == len(rows) - 1

    end(sessions.pop())  # its samples are the last in the queue
    assert wait_until(lambda: bridge.load["lag_s"] >= FULL_LAG_S, timeout=30)
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                          "student": "student-load-x"})
    _refused(r, "live")
    assert "full" in r.json()["detail"]
    for session_id in reversed(sessions):
        end(session_id)
    # Once the backlog is gone and the window has passed, starts are taken again.
    assert wait_until(lambda: not bridge.load["full"], timeout=30)
    client.post(f"/v1/sessions/{_start(client, library_id, 'student-load-y')}/end")


def test_load_is_the_busy_fraction_and_the_longest_wait_of_the_window():
    load = Load(window_s=5.0, now=0.0)
    for i in range(1, 3001):  # 30 s of 10 ms passes, busy 8 ms each
        load.waited(0.002, now=i * 0.01 - 0.008)
        load.add(0.008, now=i * 0.01)
    assert load.duty == pytest.approx(0.8, rel=0.01)
    assert load.lag_s == pytest.approx(0.002)
    load.waited(0.3, now=30.0)  # one late message in 500 is not a late loop
    assert load.lag_s < 0.01
    load.waited(0.3, now=30.0, inputs=20)  # but 21 in 520 are
    load.add(0.5, now=30.5)
    assert load.lag_s == pytest.approx(0.3)
    assert load.duty > 0.8
    for i in range(1, 501):  # 5 s of idle passes: the waits leave the window
        load.waited(0.0, now=30.5 + i * 0.01)
        load.add(0.0, now=30.5 + i * 0.01)
    assert load.lag_s == 0.0
    assert load.duty < 0.8 * 0.5


def test_a_start_needs_one_database_connection(client):
    # A start holds SQLite's write lock; had it waited for a second pooled connection,
    # the writers holding the others (waiting for that lock) would deadlock with it
    # until the busy timeout (seen as minutes of stalled storage under a class's load).
    from sqlalchemy import create_engine
    from sqlalchemy.pool import QueuePool

    library_id = expert_library(client, n=8, seed=23)
    sessions = client.app.state.sessions
    engine = sessions.kw["bind"]
    extra = {"connect_args": {"check_same_thread": False}} if engine.url.get_backend_name(
        ) == "sqlite" else {}
    narrow = create_engine(engine.url, poolclass=QueuePool, pool_size=1, max_overflow=0,
                           pool_timeout=10, **extra)
    sessions.configure(bind=narrow)
    try:
        started = time.monotonic()
        session_id = _start(client, library_id, "student-one-connection")
        assert time.monotonic() - started < 5
    finally:
        sessions.configure(bind=engine)
        narrow.dispose()
    assert client.post(f"/v1/sessions/{session_id}/end").status_code == 200
