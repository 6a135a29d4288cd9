"""Bearer tokens with roles, and the loopback-only rule without them."""

import pytest
from fastapi.testclient import TestClient
from support import expert_library

from mdssb import synthetic
from service.app import create_app
from service.settings import Settings

TOKENS = "admin:a-secret,researcher:r-secret,student:s-secret,student:s2-secret"


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("auth"), workers=0, tokens=TOKENS)
    with TestClient(create_app(settings)) as client:
        yield client


def auth(token):
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def body():
    return synthetic.extraction(11, seed=2, duration_s=6).to_dict()


def test_no_or_unknown_token_is_401(secured):
    r = secured.get("/v1/teeth")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert r.headers["content-type"] == "application/problem+json"
    assert secured.get("/v1/teeth", headers=auth("wrong")).status_code == 401
    assert secured.get("/v1/teeth", headers={"Authorization": "Basic abc"}).status_code == 401
    assert secured.get("/healthz").status_code == 200  # probes need no token


@pytest.mark.parametrize("token", ["a-secret", "r-secret"])
def test_admins_and_researchers_upload_and_run_jobs(secured, body, token):
    assert secured.post("/v1/extractions", json=body, headers=auth(token)).status_code == 201
    assert secured.post("/v1/jobs", json={}, headers=auth(token)).status_code == 202
    assert secured.get("/v1/extractions", headers=auth(token)).status_code == 200


def test_students_read_reference_data_but_cannot_upload_or_run_jobs(secured, body):
    before = secured.get("/v1/extractions", headers=auth("a-secret")).json()["total"]
    assert secured.get("/v1/teeth/21", headers=auth("s-secret")).status_code == 200
    r = secured.post("/v1/extractions", json=body, headers=auth("s-secret"))
    assert r.status_code == 403 and r.json()["title"] == "Forbidden"
    assert secured.post("/v1/jobs", json={}, headers=auth("s-secret")).status_code == 403
    listed = secured.get("/v1/extractions", headers=auth("s-secret"))
    assert listed.status_code == 200
    assert secured.get("/v1/extractions", headers=auth("a-secret")).json()["total"] == before


def test_without_tokens_only_loopback_is_served(tmp_path):
    assert "loopback only" in Settings(data_dir=tmp_path, host="127.0.0.1").check_bind()
    with pytest.raises(SystemExit, match="refusing to bind 0.0.0.0"):
        Settings(data_dir=tmp_path, host="0.0.0.0").check_bind()
    assert Settings(data_dir=tmp_path, host="0.0.0.0", tokens=TOKENS).check_bind() is None
    with pytest.raises(ValueError, match="role:token"):
        Settings(data_dir=tmp_path, tokens="wizard:x")


@pytest.fixture(scope="module")
def library_id(secured):
    return expert_library(secured, n=12, seed=5, headers=auth("r-secret"))


def start(secured, library_id, token):
    body = {"library_id": library_id, "tooth": 21}
    if not token.startswith("s"):  # a student's session is its token's own name's
        body["student"] = token
    r = secured.post("/v1/sessions", headers=auth(token), json=body)
    assert r.status_code == 201, r.text
    return r.json()


def test_a_student_reaches_only_the_sessions_it_started(secured, library_id):
    mine, theirs = start(secured, library_id, "s-secret"), start(secured, library_id, "s2-secret")
    assert secured.get(f"/v1/sessions/{mine['id']}", headers=auth("s-secret")).status_code == 200
    r = secured.get(f"/v1/sessions/{theirs['id']}", headers=auth("s-secret"))
    assert r.status_code == 403 and r.headers["content-type"] == "application/problem+json"
    assert secured.post(f"/v1/sessions/{theirs['id']}/end",
                        headers=auth("s-secret")).status_code == 403
    listed = secured.get("/v1/sessions", headers=auth("s-secret")).json()
    assert {s["id"] for s in listed["items"]} == {mine["id"]}
    everyone = secured.get("/v1/sessions", headers=auth("r-secret")).json()
    assert {mine["id"], theirs["id"]} <= {s["id"] for s in everyone["items"]}
    assert secured.get("/v1/live", headers=auth("s-secret")).status_code == 403


def test_a_session_token_reaches_its_session_only(secured, library_id):
    one, other = start(secured, library_id, "r-secret"), start(secured, library_id, "a-secret")
    token = one["token"]
    assert secured.get(f"/v1/sessions/{one['id']}", headers=auth(token)).status_code == 200
    assert secured.get(f"/v1/sessions/{other['id']}", headers=auth(token)).status_code == 403
    assert secured.get("/v1/sessions", headers=auth(token)).status_code == 403
    assert secured.get("/v1/extractions", headers=auth(token)).status_code == 401
    r = secured.post("/v1/sessions", headers=auth(token),
                     json={"library_id": library_id, "tooth": 21, "student": "x"})
    assert r.status_code == 403
    assert secured.post(f"/v1/sessions/{one['id']}/end", headers=auth(token)).status_code == 200
    assert secured.post(f"/v1/sessions/{one['id']}/promote", headers=auth(token),
                        json={"successful": True}).status_code == 403
    # A browser's EventSource sends the token in the query.
    with secured.stream("GET", f"/v1/sessions/{one['id']}/events",
                        params={"access_token": token}) as r:
        assert r.status_code == 200 and "event: ended" in "".join(r.iter_text())
    assert secured.get(f"/v1/sessions/{one['id']}/events",
                       params={"access_token": "wrong"}).status_code == 401
    assert secured.get(f"/v1/sessions/{one['id']}", params={"access_token": token}
                       ).status_code == 401  # only the event stream reads the query


def test_only_teachers_promote(secured, library_id):
    s = start(secured, library_id, "s-secret")
    secured.post(f"/v1/sessions/{s['id']}/end", headers=auth("s-secret"))
    r = secured.post(f"/v1/sessions/{s['id']}/promote", headers=auth("s-secret"),
                     json={"successful": True})
    assert r.status_code == 403
    # Nothing was recorded, so a teacher's promotion is refused for want of samples.
    r = secured.post(f"/v1/sessions/{s['id']}/promote", headers=auth("r-secret"),
                     json={"successful": True})
    assert r.status_code == 409 and r.json()["errors"][0]["field"] == "session_id"
