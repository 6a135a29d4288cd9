"""Named tokens: the student of a session is the student token's own name, teachers name
any student; and a session token only reads once its session has ended (issue 13)."""

from __future__ import annotations

import asyncio
import hashlib
import json

import pytest
from fastapi.testclient import TestClient
from support import expert_library

from service.api.body_guard import BodyGuard
from service.app import create_app
from service.settings import Settings

TOKENS = ("admin:a-secret,researcher:r-secret:Dr. Rao,student:s1-secret:ana,"
          "student:s2-secret")
PROBLEM = "application/problem+json"


def auth(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("named"), workers=0, tokens=TOKENS)
    with TestClient(create_app(settings)) as client:
        yield client


@pytest.fixture(scope="module")
def library_id(secured):
    return expert_library(secured, n=10, seed=5, headers=auth("r-secret"))


def start(client, token: str, library_id: str, **fields):
    return client.post("/v1/sessions", headers=auth(token),
                       json={"library_id": library_id, "tooth": 21, **fields})


def is_problem(r, status: int, field: str):
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == PROBLEM
    assert [e["field"] for e in r.json()["errors"]] == [field], r.json()


# -- the token format --------------------------------------------------------------------


def test_tokens_may_carry_a_name_and_role_token_pairs_still_work(tmp_path):
    s = Settings(data_dir=tmp_path, tokens=TOKENS)
    assert s.token_roles == {"a-secret": "admin", "r-secret": "researcher",
                             "s1-secret": "student", "s2-secret": "student"}
    derived = "student-" + hashlib.sha256(b"s2-secret").hexdigest()[:12]
    assert s.token_names == {"a-secret": "admin-" + hashlib.sha256(b"a-secret").hexdigest()[:12],
                             "r-secret": "Dr. Rao", "s1-secret": "ana", "s2-secret": derived}
    # Derived names are the same on every start, and tell nothing of the token.
    assert Settings(data_dir=tmp_path, tokens=TOKENS).token_names == s.token_names
    assert "s2-secret" not in derived


@pytest.mark.parametrize("tokens", ["student:s:", "student:s:  ", "student::ana",
                                    f"student:s:{'x' * 201}", "wizard:s:ana"])
def test_a_bad_entry_is_refused_at_start_up(tmp_path, tokens):
    with pytest.raises(ValueError, match="entry 1"):
        Settings(data_dir=tmp_path, tokens=tokens)


# -- whose session it is -----------------------------------------------------------------


def test_a_student_starts_sessions_under_its_own_name(secured, library_id):
    r = start(secured, "s1-secret", library_id)
    assert r.status_code == 201, r.text
    assert r.json()["student"] == "ana"
    again = start(secured, "s1-secret", library_id, student="ana")
    assert again.status_code == 201 and again.json()["student"] == "ana"
    unnamed = start(secured, "s2-secret", library_id)
    assert unnamed.status_code == 201
    assert unnamed.json()["student"] == Settings(tokens=TOKENS).token_names["s2-secret"]


def test_a_student_cannot_start_a_session_under_another_name(secured, library_id):
    before = secured.get("/v1/sessions", headers=auth("r-secret")).json()["total"]
    for name in ("ben", "Ana", ""):
        r = start(secured, "s1-secret", library_id, student=name)
        if name:
            is_problem(r, 403, "student")
            assert "'ana'" in r.json()["detail"]
        else:
            is_problem(r, 422, "student")
    assert secured.get("/v1/sessions", headers=auth("r-secret")).json()["total"] == before


def test_teachers_name_any_student_and_must_name_one(secured, library_id):
    for token in ("a-secret", "r-secret"):
        r = start(secured, token, library_id, student="ben")
        assert r.status_code == 201 and r.json()["student"] == "ben"
        is_problem(start(secured, token, library_id), 422, "student")
        is_problem(start(secured, token, library_id, student=None), 422, "student")


def test_without_tokens_everyone_is_a_teacher_who_names_the_student(client):
    library_id = expert_library(client, n=10, seed=6)
    is_problem(client.post("/v1/sessions", json={"library_id": library_id, "tooth": 21}),
               422, "student")


def test_the_schema_says_student_is_optional(secured):
    schema = secured.get("/openapi.json").json()["components"]["schemas"]["SessionIn"]
    assert "student" not in schema["required"]
    assert "own name" in schema["properties"]["student"]["description"]


# -- a session token after the end -------------------------------------------------------


def test_an_ended_sessions_token_reads_and_writes_nothing(secured, library_id):
    s = start(secured, "s1-secret", library_id).json()
    token, sid = s["token"], s["id"]
    # Active: the token sends a body as far as the route, whose own rule refuses it.
    r = secured.post(f"/v1/sessions/{sid}/promote", headers=auth(token),
                     json={"successful": True})
    assert r.status_code == 403 and "role" in r.json()["detail"]
    assert secured.post(f"/v1/sessions/{sid}/end", headers=auth(token)).status_code == 200
    # Ended: reading still works.
    assert secured.get(f"/v1/sessions/{sid}", headers=auth(token)).json()["state"] == "ended"
    with secured.stream("GET", f"/v1/sessions/{sid}/events",
                        params={"access_token": token}) as events:
        assert events.status_code == 200 and "event: ended" in "".join(events.iter_text())
    # Ending again is the conflict it is for every caller.
    is_problem(secured.post(f"/v1/sessions/{sid}/end", headers=auth(token)), 409,
               "session_id")
    # Any other write is refused, with a body or without one, before the route.
    for path, body in ((f"/v1/sessions/{sid}/promote", {"successful": True}),
                       ("/v1/sessions", {"library_id": library_id, "tooth": 21}),
                       ("/v1/jobs", {})):
        r = secured.post(path, headers=auth(token), json=body)
        assert r.status_code == 403, (path, r.text)
        assert "has ended" in r.json()["detail"], r.text
    r = secured.post(f"/v1/sessions/{sid}/promote", headers=auth(token))
    assert r.status_code == 403 and "has ended" in r.json()["detail"]


def test_the_body_guard_refuses_a_body_from_an_ended_sessions_token_unread():
    async def app(*_):
        raise AssertionError("the request reached the application")

    async def receive():
        raise AssertionError("the body was read")

    sent = []

    async def send(message):
        sent.append(message)

    states = {"live": "active", "over": "ended"}
    guard = BodyGuard(app, {"a-secret": "admin"}, states.get, upload_limit=1 << 20,
                      limit=1 << 20)
    scope = {"type": "http", "method": "POST", "path": "/v1/sessions/x/promote",
             "headers": [(b"content-length", b"20"), (b"authorization", b"Bearer over")]}
    asyncio.run(guard(scope, receive, send))
    assert sent[0]["status"] == 403
    assert "has ended" in json.loads(sent[1]["body"])["detail"]
