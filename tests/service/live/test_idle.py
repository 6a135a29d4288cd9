"""Idle sessions end by themselves: the real app, its bridge and a Zenoh rig."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from support import expert_library, wait_until

from mdssb import synthetic
from service.app import create_app
from service.settings import Settings
from service.store import queries
from service.store.engine import transaction
from service.tools.rig import Rig, rows_of

#: Small, so that a test waits seconds; the default is 600 s.
IDLE_S = 2.0


@pytest.fixture(scope="module")
def settings(database_url, tmp_path_factory):
    return Settings(database_url=database_url, data_dir=tmp_path_factory.mktemp("data"),
                    workers=0, session_idle_s=IDLE_S)


@pytest.fixture(scope="module")
def library_id(client):
    return expert_library(client, n=24, seed=3)


def start(client, library_id, tooth=11) -> dict:
    r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": tooth,
                                          "student": "student-idle"})
    assert r.status_code == 201, r.text
    return r.json()


def stored_row(client, session_id):
    with transaction(client.app.state.sessions, read_only=True) as db:
        return queries.get_live_session(db, session_id)


def streamed(client, session_id) -> list[dict]:
    with client.stream("GET", f"/v1/sessions/{session_id}/events") as r:
        text = "".join(r.iter_text())
    return [json.loads(line[5:]) for line in text.splitlines() if line.startswith("data:")]


def test_an_idle_session_ends_by_itself_with_its_ended_event_and_summary(client, library_id):
    s = start(client, library_id)
    rig = Rig(s["endpoints"][0])
    try:
        rig.listen(s["id"])
        sent = rig.stream(s["id"], rows_of(synthetic.extraction(11, seed=7, duration_s=6.0)),
                          batch=20, speed=0)
        assert rig.wait_for(s["id"], "ended", timeout=IDLE_S + 15)
        published = [e for _, e in rig.events(s["id"])]
        ended_at = next(t for t, e in rig.events(s["id"]) if e["type"] == "ended")
    finally:
        rig.close()
    # Not before it was idle: IDLE_S after the last sample (the sweep runs every second).
    assert ended_at - sent[-1] >= IDLE_S - 0.1
    assert published[-1] == {"type": "ended", "segments": 6, "last_seq": 599}
    state = client.get(f"/v1/sessions/{s['id']}").json()
    assert state["state"] == "ended" and state["ended_at"] is not None
    assert state["counts"]["stored"] == 600 and len(state["labels"]["segment_labels"]) == 6
    assert state["feedback"]["n_samples"] == 600
    # Stored as POST .../end stores it: the event log the rig heard, replayed.
    assert streamed(client, s["id"]) == published


def test_a_session_that_never_got_a_sample_ends_too(client, library_id):
    s = start(client, library_id, tooth=21)
    row = wait_until(lambda: (lambda r: r if r.state == "ended" else None)(
        stored_row(client, s["id"])), "the idle end", timeout=IDLE_S + 15)
    assert row.events == [{"type": "ended", "segments": 0, "last_seq": None}]
    assert row.summary["labels"] == {"segment_labels": [], "primitives": []}


def test_a_session_left_idle_across_a_restart_ends_by_itself(client, library_id, settings,
                                                            tmp_path):
    # The first service waits ten minutes; it stops (a restart) before that.
    first = Settings(database_url=settings.database_url, data_dir=tmp_path, workers=0)
    with TestClient(create_app(first), base_url="http://127.0.0.1") as before:
        s = start(before, library_id, tooth=36)
        rig = Rig(s["endpoints"][0])
        try:
            rig.stream(s["id"], rows_of(synthetic.extraction(36, seed=8, duration_s=6.0))[:400],
                       batch=20, speed=0)
            wait_until(lambda: before.get(f"/v1/sessions/{s['id']}").json()["last_seq"] == 399)
        finally:
            rig.close()
    assert stored_row(client, s["id"]).state == "active"
    # Nobody asks for the session or sends to it: the running service (IDLE_S) finds it
    # labelled by no live instance, takes it over after IDLE_S and ends it.
    row = wait_until(lambda: (lambda r: r if r.state == "ended" else None)(
        stored_row(client, s["id"])), "the idle end after the restart", timeout=IDLE_S + 20)
    assert row.instance == client.app.state.live.name
    assert row.counts["stored"] == 400 and row.last_seq == 399
    assert len(row.summary["labels"]["segment_labels"]) == 4
    assert row.events[-1] == {"type": "ended", "segments": 4, "last_seq": 399}
