"""Per-caller limits: active sessions and open event streams, answered 429 + Retry-After.

The app is served by uvicorn on a real socket (in this process), since an event stream
of an active session stays open and a dropped connection must free its slot.
"""

from __future__ import annotations

import threading
import time
import uuid
from contextlib import ExitStack, contextmanager

import httpx
import pytest
import uvicorn
from support import expert_library, wait_until

from service.api.deps import token_hash
from service.app import create_app
from service.live.transport import free_port
from service.settings import Settings

ADMIN, RESEARCHER, STUDENT_A, STUDENT_B = "a-secret", "r-secret", "s-secret", "s2-secret"
TOKENS = f"admin:{ADMIN},researcher:{RESEARCHER},student:{STUDENT_A},student:{STUDENT_B}"
IDLE_S = 120.0
PROBLEM = "application/problem+json"


class Http(httpx.Client):
    """A client of the served app that also knows the app (for `expert_library`)."""

    def __init__(self, app, base_url: str):
        super().__init__(base_url=base_url, timeout=30)
        self.app = app


@pytest.fixture(scope="module")
def served(database_url, tmp_path_factory):
    port = free_port()
    settings = Settings(database_url=database_url, data_dir=tmp_path_factory.mktemp("limits"),
                        workers=0, tokens=TOKENS, session_idle_s=IDLE_S,
                        max_sessions_per_student=2, max_sessions_per_teacher=3,
                        max_streams_per_student=2, max_streams_per_teacher=3)
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port,
                                           log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started, "the server to start", timeout=60)
    with Http(app, f"http://127.0.0.1:{port}") as client:
        yield client
    server.should_exit = True
    thread.join(timeout=30)


def auth(token):
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def library_id(served):
    return expert_library(served, n=24, seed=3, headers=auth(ADMIN))


def post_start(served, library_id, token, **headers):
    body = {"library_id": library_id, "tooth": 11}
    if token in (ADMIN, RESEARCHER):  # a student's session is its own token's student's
        body["student"] = "student-t"
    return served.post("/v1/sessions", json=body, headers={**auth(token), **headers})


@contextmanager
def sessions(served, library_id, token, n):
    """``n`` active sessions started with ``token``, ended afterwards."""
    started = []
    try:
        for _ in range(n):
            r = post_start(served, library_id, token)
            assert r.status_code == 201, r.text
            started.append(r.json())
        yield started
    finally:
        for s in started:
            served.post(f"/v1/sessions/{s['id']}/end", headers=auth(ADMIN))


def is_429(r, limit: str, most: float):
    assert r.status_code == 429, r.text
    assert r.headers["content-type"] == PROBLEM
    assert r.json()["errors"][0]["field"] == limit, r.json()
    assert f"MDSSB_{limit.upper()}" in r.json()["detail"]
    assert 1 <= int(r.headers["retry-after"]) <= most


def test_a_students_sessions_past_its_limit_get_429_and_ending_one_frees_a_slot(
        served, library_id):
    with sessions(served, library_id, STUDENT_A, 2) as mine:
        r = post_start(served, library_id, STUDENT_A)
        # The slot frees when one of them has been idle for IDLE_S: nothing was sent.
        is_429(r, "max_sessions_per_student", IDLE_S)
        assert "2 active sessions" in r.json()["detail"]
        with sessions(served, library_id, STUDENT_B, 2):  # not affected
            assert post_start(served, library_id, STUDENT_B).status_code == 429
        assert served.post(f"/v1/sessions/{mine[0]['id']}/end",
                           headers=auth(STUDENT_A)).status_code == 200
        with sessions(served, library_id, STUDENT_A, 1):
            assert post_start(served, library_id, STUDENT_A).status_code == 429


def test_a_replayed_start_is_not_counted_as_a_new_session(served, library_id):
    key = {"Idempotency-Key": f"limits-{uuid.uuid4()}"}
    first = post_start(served, library_id, STUDENT_A, **key)
    assert first.status_code == 201, first.text
    try:
        with sessions(served, library_id, STUDENT_A, 1):  # at the limit now
            again = post_start(served, library_id, STUDENT_A, **key)
            assert again.status_code == 201 and again.json()["id"] == first.json()["id"]
            assert again.headers["idempotent-replayed"] == "true"
            other = {"Idempotency-Key": f"limits-{uuid.uuid4()}"}
            assert post_start(served, library_id, STUDENT_A, **other).status_code == 429
    finally:
        served.post(f"/v1/sessions/{first.json()['id']}/end", headers=auth(ADMIN))


def test_teachers_have_a_limit_of_their_own_per_token(served, library_id):
    with sessions(served, library_id, ADMIN, 3):
        is_429(post_start(served, library_id, ADMIN), "max_sessions_per_teacher", IDLE_S)
        with sessions(served, library_id, RESEARCHER, 1), \
                sessions(served, library_id, STUDENT_A, 1):
            pass


def open_streams(served, session_id, token, n, stack):
    """``n`` event streams of a session, held open in ``stack``; their first answers."""
    return [stack.enter_context(served.stream("GET", f"/v1/sessions/{session_id}/events",
                                              headers=auth(token)))
            for _ in range(n)]


def test_event_streams_past_the_limit_get_429_and_a_dropped_one_frees_its_slot(
        served, library_id):
    streams = served.app.state.streams
    with sessions(served, library_id, STUDENT_A, 1) as (s,), \
            sessions(served, library_id, STUDENT_B, 1) as (other,):
        with ExitStack() as stack:
            first = open_streams(served, s["id"], STUDENT_A, 2, stack)
            assert [r.status_code for r in first] == [200, 200]
            assert streams.held(token_hash(STUDENT_A)) == 2
            is_429(served.get(f"/v1/sessions/{s['id']}/events", headers=auth(STUDENT_A)),
                   "max_streams_per_student", 60)
            # The session's own token is a caller of its own; another student too.
            mine = open_streams(served, s["id"], s["token"], 2, stack)
            theirs = open_streams(served, other["id"], STUDENT_B, 1, stack)
            assert [r.status_code for r in mine + theirs] == [200, 200, 200]
        # The connections were closed with nothing read: the service frees their slots.
        wait_until(lambda: streams.held(token_hash(STUDENT_A)) == 0, "the slots to free",
                   timeout=10)
        assert streams.held(f"session:{s['id']}") == streams.held(
            token_hash(STUDENT_B)) == 0
        with ExitStack() as stack:
            again = open_streams(served, s["id"], STUDENT_A, 2, stack)
            assert [r.status_code for r in again] == [200, 200]


def test_the_new_tokens_of_a_repeated_start_share_their_sessions_stream_slots(
        served, library_id):
    # Each repeated start hands out a new token for the same session (the last one
    # replaces the others), while the streams opened with the earlier ones stay open:
    # they count as the session's, not as a fresh caller's each.
    key = {"Idempotency-Key": f"streams-{uuid.uuid4()}"}
    session_id, answers = None, []
    with ExitStack() as stack:
        for _ in range(3):
            started = post_start(served, library_id, STUDENT_A, **key).json()
            session_id = started["id"]
            answers.append(served.stream("GET", f"/v1/sessions/{session_id}/events",
                                         headers=auth(started["token"])))
            answers[-1] = stack.enter_context(answers[-1])
        try:
            assert [r.status_code for r in answers[:2]] == [200, 200]
            assert answers[2].status_code == 429
            assert answers[2].read() and "max_streams_per_student" in answers[2].text
        finally:
            served.post(f"/v1/sessions/{session_id}/end", headers=auth(ADMIN))


def test_a_stream_that_ends_with_its_session_frees_its_slot(served, library_id):
    streams, key = served.app.state.streams, token_hash(STUDENT_A)
    with sessions(served, library_id, STUDENT_A, 1) as (s,):
        texts = []

        def follow():
            with served.stream("GET", f"/v1/sessions/{s['id']}/events",
                               headers=auth(STUDENT_A)) as r:
                texts.append("".join(r.iter_text()))

        followers = [threading.Thread(target=follow) for _ in range(2)]
        for thread in followers:
            thread.start()
        wait_until(lambda: streams.held(key) == 2, "both streams to open", timeout=10)
        time.sleep(0.2)
        assert served.post(f"/v1/sessions/{s['id']}/end",
                           headers=auth(STUDENT_A)).status_code == 200
        for thread in followers:
            thread.join(timeout=30)
        assert len(texts) == 2 and all("event: ended" in t for t in texts)
        # Given back once the response is done, just after its last byte left.
        wait_until(lambda: streams.held(key) == 0, "the slots to free", timeout=5)
