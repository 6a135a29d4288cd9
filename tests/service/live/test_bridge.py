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


def _session_of(client, library_id: str, instance: str, heartbeat_age_s: float) -> str:
    """An active session recorded as labelled by ``instance``, whose last heartbeat is
    ``heartbeat_age_s`` old."""
    import uuid
    from datetime import timedelta

    from service import clock
    from service.store import queries
    from service.store.engine import transaction

    with transaction(client.app.state.sessions) as db:
        queries.add_instance(db, instance, "http://127.0.0.1:9", ["tcp/127.0.0.1:9"],
                             clock.now() - timedelta(seconds=heartbeat_age_s))
        return queries.add_live_session(
            db, library_id=library_id, tooth=11, group="incisor", student="late",
            lookahead_s=1.0, tooth_frame=None, token_hash=uuid.uuid4().hex,
            owner_hash=None, counts={}, instance=instance).id


def test_a_running_process_whose_heartbeat_is_late_keeps_its_sessions(client):
    # A labelling process whose heartbeat waited for SQLite's write lock beyond the lease
    # still labels its sessions, and their rigs stream to it: taken over, every sample
    # they sent it until they learnt of the new owner was lost (the 30-minute soak lost
    # parts of 2 sessions so). Its instance knows it runs; an unknown instance is gone.
    import pytest

    from service.live.ownership import LEASE_S, SUPERVISED_LEASE_S, OwnedElsewhere

    library_id = expert_library(client, n=8, seed=14)
    bridge = client.app.state.live
    late = _session_of(client, library_id, "me/1-late", LEASE_S + 5)
    gone = _session_of(client, library_id, "me/1-gone", SUPERVISED_LEASE_S + 5)
    stranger = _session_of(client, library_id, "other:1:late", LEASE_S + 5)
    bridge.owned.supervised = lambda: ["me/1-late", "me/1-gone"]
    with pytest.raises(OwnedElsewhere) as elsewhere:
        bridge.get(late)
    assert elsewhere.value.owner.name == "me/1-late"
    assert bridge.get(gone) is not None  # silent for longer than any wait for the lock
    assert bridge.get(stranger) is not None
    # A labelling process knows the instance that started it runs.
    from service.live.ownership import OwnedSessions

    assert list(OwnedSessions(None, "host:1:ab/1-cd", None, None).supervised()) == [
        "host:1:ab"]
    assert list(OwnedSessions(None, "host:1:ab", None, None).supervised()) == []


def test_a_heartbeat_that_waited_for_the_write_lock_is_stored_with_the_time_it_got_it(
        client):
    import threading

    from sqlalchemy import text

    from service import clock
    from service.store import queries
    from service.store.engine import transaction

    presence = client.app.state.live.presence
    holding = threading.Event()

    def hold():
        with transaction(client.app.state.sessions) as db:
            db.execute(text("UPDATE instances SET api_url = api_url"))
            holding.set()
            time.sleep(1.0)

    holder = threading.Thread(target=hold)
    holder.start()
    holding.wait(timeout=10)
    asked = clock.now()
    presence.beat()
    holder.join()
    with transaction(client.app.state.sessions, read_only=True) as db:
        stored = queries.get_instance(db, presence.name).heartbeat_at
    assert (stored - asked).total_seconds() >= 0.8
