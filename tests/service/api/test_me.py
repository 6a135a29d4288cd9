"""GET /v1/me: who a bearer token is, for every kind of caller."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from support import expert_library

from service.app import create_app
from service.settings import Settings

TOKENS = "admin:a-secret:Ada,researcher:r-secret:Rui,student:s-secret:Sam"


def auth(token: str) -> dict:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("me"), workers=0, tokens=TOKENS)
    with TestClient(create_app(settings)) as client:
        yield client


@pytest.mark.parametrize("token, role, name", [
    ("a-secret", "admin", "Ada"), ("r-secret", "researcher", "Rui"),
    ("s-secret", "student", "Sam")])
def test_a_named_token_is_its_role_and_name(secured, token, role, name):
    r = secured.get("/v1/me", headers=auth(token))
    assert r.status_code == 200, r.text
    assert r.json() == {"role": role, "name": name, "session_id": None, "auth": True}


def test_a_sessions_token_is_that_session_even_once_ended(secured):
    library_id = expert_library(secured, n=8, seed=2, headers=auth("r-secret"))
    started = secured.post("/v1/sessions", headers=auth("s-secret"),
                           json={"library_id": library_id, "tooth": 11}).json()
    expected = {"role": "session", "name": None, "session_id": started["id"], "auth": True}
    assert secured.get("/v1/me", headers=auth(started["token"])).json() == expected
    ended = secured.post(f"/v1/sessions/{started['id']}/end", headers=auth("s-secret"))
    assert ended.status_code == 200, ended.text
    assert secured.get("/v1/me", headers=auth(started["token"])).json() == expected


@pytest.mark.parametrize("headers", [auth("no-such-token"), {"Authorization": "Basic x"},
                                     {"Authorization": "Bearer "}])
def test_an_unknown_or_malformed_token_is_a_401(secured, headers):
    r = secured.get("/v1/me", headers=headers)
    assert r.status_code == 401
    assert r.headers["content-type"] == "application/problem+json"
    assert r.headers["www-authenticate"] == "Bearer"


def test_no_token_at_all_is_no_role_and_says_a_token_is_asked_for(secured):
    # A page opened afresh asks before it has a token: no refusal for it to log.
    r = secured.get("/v1/me")
    assert r.status_code == 200, r.text
    assert r.json() == {"role": None, "name": None, "session_id": None, "auth": True}
    # Nothing else opens to a missing token.
    assert secured.get("/v1/libraries").status_code == 401
    assert secured.get("/v1/sessions").status_code == 401


def test_the_reference_says_role_may_be_null(secured):
    me = secured.get("/openapi.json").json()["components"]["schemas"]["Me"]
    assert {"type": "null"} in me["properties"]["role"]["anyOf"]
    assert "401" in secured.get("/openapi.json").json()["paths"]["/v1/me"]["get"]["responses"]


def test_without_tokens_everyone_is_admin_and_auth_is_off(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, workers=0, tokens=""))
    with TestClient(app, base_url="http://127.0.0.1:8000") as client:
        r = client.get("/v1/me", headers=auth("anything"))
    assert r.json() == {"role": "admin", "name": None, "session_id": None, "auth": False}


def test_the_page_and_the_reference_need_no_token(secured):
    for path in ("/", "/docs", "/redoc", "/static/js/core.js"):
        r = secured.get(path)
        assert r.status_code == 200, path
    assert secured.get("/").headers["cache-control"] == "no-cache"
    assert "/v1/me" in secured.get("/openapi.json").json()["paths"]
    assert "/" not in secured.get("/openapi.json").json()["paths"]
