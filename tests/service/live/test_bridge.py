"""The bridge in this process, over a real database: where its models come from."""

from __future__ import annotations

import time

from support import expert_library

from service.store.library_models import library_models


def test_sessions_take_their_models_from_the_shared_bounded_cache(client, monkeypatch):
    libraries = [expert_library(client, n=8, seed=seed) for seed in (8, 9, 10)]
    monkeypatch.setattr(library_models, "capacity", 2)
    for library_id in [*libraries, libraries[0]]:  # the first again, once it was dropped
        r = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                              "student": "student-cache"})
        assert r.status_code == 201, r.text
        assert client.post(f"/v1/sessions/{r.json()['id']}/end").status_code == 200
    assert len(library_models) == 2


def test_what_is_published_while_the_bridge_stops_is_still_sent(settings, tmp_path):
    # Work and store stop first and may publish on their way out (the last labels, the
    # end of a session the idle sweep ends); the send thread goes on until they are done.
    import time

    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.tools.rig import Rig

    app = create_app(settings.model_copy(update={"data_dir": tmp_path}))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        library_id = expert_library(client, n=8, seed=11)
        session = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                                    "student": "student-stop"}).json()
        rig = Rig(session["endpoints"][0])
        try:
            rig.listen(session["id"])
            time.sleep(0.5)  # the subscription reaches the service
            bridge = app.state.live
            bridge._stop.set()  # as LiveBridge.stop does first
            time.sleep(0.3)  # longer than the send thread's wait for a message
            bridge.transport.publish(session["id"], "labels", [{"type": "last"}])
            assert rig.wait_for(session["id"], "last", timeout=5)
        finally:
            rig.close()


def test_two_ends_of_one_session_at_once_end_it_once(client):
    # A REST end and the idle sweep may meet: the second finds the session ended.
    import threading

    library_id = expert_library(client, n=8, seed=12)
    session = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                                "student": "student-twice"}).json()
    bridge = client.app.state.live
    start, results = threading.Barrier(2), []

    def end():
        start.wait()
        results.append(bridge.end(session["id"]))

    threads = [threading.Thread(target=end) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert sorted(r is None for r in results) == [False, True]
    events = client.get(f"/v1/sessions/{session['id']}").json()
    assert events["state"] == "ended"
    stream = client.get(f"/v1/sessions/{session['id']}/events").text
    assert stream.count("event: ended") == 1


def test_what_the_bridge_remembers_of_ended_sessions_is_bounded(monkeypatch):
    # A service that runs for months must not keep an entry for every session ever.
    from service.live import ownership
    from service.live.ownership import OwnedSessions
    from service.store.states import SessionState

    monkeypatch.setattr(ownership, "KNOWN_ENDED", 3)
    dropped = []
    owned = OwnedSessions(None, "me", build=None, on_drop=dropped.append)
    for i in range(5):
        owned.register(f"s{i}", object())
        owned.ended(f"s{i}")
    assert owned.known == dict.fromkeys(["s2", "s3", "s4"], SessionState.ENDED)
    assert dropped == [f"s{i}" for i in range(5)] and len(owned) == 0


def test_a_takeover_waiting_for_the_database_holds_up_no_request_that_holds_it(client):
    # A start holds the database (SQLite's write lock, or the rows it wrote) and then asks
    # how many sessions are labelled here; a takeover waits for the database. The
    # takeover must not hold the sessions' lock meanwhile, or both wait for good (the
    # 30-minute soak with two labelling processes stopped so, all requests behind them).
    import threading
    import uuid

    from sqlalchemy import text

    from service.store import queries
    from service.store.engine import transaction

    library_id = expert_library(client, n=8, seed=13)
    bridge = client.app.state.live
    with transaction(client.app.state.sessions) as db:
        orphan = queries.add_live_session(
            db, library_id=library_id, tooth=11, group="incisor", student="orphan",
            lookahead_s=1.0, tooth_frame=None, token_hash=uuid.uuid4().hex,
            owner_hash=None, counts={}, instance="gone:1:0000").id
    taken, counted = [], []
    holding, done = threading.Event(), threading.Event()

    def hold_then_count():
        with transaction(client.app.state.sessions) as db:
            db.execute(text("UPDATE live_sessions SET last_seq = last_seq WHERE id = :id"),
                       {"id": orphan})
            holding.set()
            time.sleep(0.5)  # the takeover is waiting for the database now
            counted.append(len(bridge.owned))
            done.wait(timeout=5)  # and it keeps waiting while this goes on

    holder = threading.Thread(target=hold_then_count)
    holder.start()
    holding.wait(timeout=10)
    taker = threading.Thread(target=lambda: taken.append(bridge.get(orphan)))
    taker.start()
    deadline = time.monotonic() + 5
    while not counted and time.monotonic() < deadline:
        time.sleep(0.01)
    done.set()
    holder.join(timeout=60)
    taker.join(timeout=60)
    assert counted, "the count waited behind the takeover"
    assert taken and taken[0] is not None  # taken over once the database was free
    assert bridge.end(orphan) is not None
