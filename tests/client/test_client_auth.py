"""AuthError from a service with tokens, and what a retried session start hands out."""

from __future__ import annotations

import uuid

import pytest
from mdssb_client import AuthError, Client, Conflict, SessionCreated
from sdk_support import Service, build_library, upload

from mdssb import synthetic

TOKENS = "admin:a-token,researcher:r-token,student:s-token,student:s2-token"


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
            other.start_session(library_on_secured, 44, "student-r", idempotency_key=key)
        assert conflict.value.fields == ["Idempotency-Key"]
        assert [s.id for s in student.sessions(student="student-r")] == [first.id]
        assert list(other.sessions(student="student-r")) == []
