"""A service with tokens: AuthError, what a retried session start hands out, and live
payloads sealed with the session's token."""

from __future__ import annotations

import hashlib
import json
import uuid

import pytest
import zenoh
from mdssb_client import (
    AuthError,
    Client,
    Conflict,
    SessionCreated,
    StudentSession,
    ValidationFailed,
)
from sdk_support import Service, build_library, upload
from support import wait_until

from mdssb import synthetic
from service.live.sealing import Seal
from service.live.transport import zenoh_config
from service.live.wire import session_key

TOKENS = "admin:a-token,researcher:r-token,student:s-token:student-r,student:s2-token"


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    with Service(tmp_path_factory.mktemp("client-auth"), tokens=TOKENS) as s:
        yield s


@pytest.fixture(scope="module")
def library_on_secured(secured):
    with Client(secured.url, "r-token") as teacher:
        return build_library(teacher, 6, seed=21)[0].library_id


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(44, seed=3, duration_s=5)


def test_missing_and_unknown_tokens_are_401(secured):
    for token in (None, "not-a-token"):
        with Client(secured.url, token) as anonymous:
            assert anonymous.health().status == "ok"  # probes need no token
            with pytest.raises(AuthError) as caught:
                anonymous.teeth()
            assert caught.value.status == 401 and caught.value.problem["status"] == 401
            assert caught.value.title == "Unauthorized"


def test_a_student_may_read_but_not_upload_403(secured, recording):
    with Client(secured.url, "s-token") as student, Client(secured.url, "r-token") as teacher:
        assert student.tooth(44).group == "premolar"
        with pytest.raises(AuthError) as caught:
            upload(student, recording)
        assert caught.value.status == 403 and caught.value.title == "Forbidden"
        with pytest.raises(AuthError):
            student.submit_job()
        stored = upload(teacher, recording)
        assert student.extraction(stored.id).id == stored.id


def test_a_replayed_start_hands_out_a_new_token_and_is_refused_to_another_caller(
        secured, library_on_secured):
    key = str(uuid.uuid4())
    with Client(secured.url, "s-token") as student, Client(secured.url, "s2-token") as other:
        first = student.start_session(library_on_secured, 44, "student-r", idempotency_key=key)
        again = student.start_session(library_on_secured, 44, "student-r", idempotency_key=key)
        assert isinstance(again, SessionCreated)
        assert again.id == first.id and again.token != first.token
        with Client(secured.url, again.token) as session_token:
            assert session_token.session(first.id).state == "active"
        with Client(secured.url, first.token) as replaced, pytest.raises(AuthError) as old:
            replaced.session(first.id)
        assert old.value.status == 401
        with pytest.raises(Conflict) as conflict:
            other.start_session(library_on_secured, 44, idempotency_key=key)
        assert conflict.value.fields == ["Idempotency-Key"]
        assert [s.id for s in student.sessions(student="student-r")] == [first.id]
        assert list(other.sessions(student="student-r")) == []


def test_a_student_starts_sessions_as_itself_and_a_teacher_names_the_student(
        secured, library_on_secured):
    with Client(secured.url, "s-token") as student, Client(secured.url, "r-token") as teacher:
        mine = student.start_session(library_on_secured, 44)
        assert mine.student == "student-r"
        with pytest.raises(AuthError) as refused:
            student.start_session(library_on_secured, 44, "someone-else")
        assert refused.value.status == 403 and refused.value.fields == ["student"]
        assert teacher.start_session(library_on_secured, 44, "student-q").student == "student-q"
        with pytest.raises(ValidationFailed) as unnamed:
            teacher.start_session(library_on_secured, 44)
        assert unnamed.value.fields == ["student"]


def test_forged_feedback_and_a_forged_end_never_reach_the_student(secured, library_on_secured):
    """With tokens every payload is sealed: what a peer without the token puts on the
    session's keys never reaches the student."""
    attacker = zenoh.open(zenoh_config("client", [], [secured.endpoint]))
    wrong = hashlib.sha256(b"a guessed token").digest()
    try:
        with Client(secured.url, "s-token") as api, \
                StudentSession(api, library_id=library_on_secured, tooth=11) as live:
            assert live.created.sealing == "mdssb.sealed.v1"
            for kind, event in (("feedback", {"summary": "well done, you may stop"}),
                                ("labels", [{"type": "ended"}])):
                key = session_key(live.id, kind)
                attacker.put(key, json.dumps(event))
                attacker.put(key, Seal(key, wrong).seal(json.dumps(event).encode()))
            wait_until(lambda: live.refused >= 4, "the forged messages refused", 10)
            assert not any(e.get("type") == "ended" for e in live.received)
            assert "you may stop" not in json.dumps(live.feedback)
            e = synthetic.extraction(11, seed=8, duration_s=5)
            live.send(e.t, e.position, e.quaternion, e.force, e.torque)
            final = live.end()
        assert final.counts.stored == len(e.t) and final.counts.rejected == 0
        assert any(ev.get("type") == "segment" for ev in live.received)
        assert live.received[-1]["type"] == "ended"
        assert live.refused == 4
    finally:
        attacker.close()
