"""Bodies are refused unread: from an unknown caller (401), or over their route's limit."""

from __future__ import annotations

import asyncio
import json

import pytest
from fastapi.testclient import TestClient

from service.api.body_guard import BodyGuard
from service.app import create_app
from service.settings import Settings

TOKENS = "admin:a-secret,student:s-secret"


def _call(guard: BodyGuard, headers: list[tuple[bytes, bytes]], method="POST",
          path="/v1/jobs") -> tuple[int, list, dict]:
    """Drive the middleware alone; the app behind it and the body must not be touched."""
    sent = []

    async def receive():
        raise AssertionError("the body was read")

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": method, "path": path, "headers": headers}
    asyncio.run(guard(scope, receive, send))
    return sent[0]["status"], sent[0]["headers"], json.loads(sent[1]["body"])


def _no_session(token: str) -> None:
    return None


def _app(*_):
    raise AssertionError("the request reached the application")


@pytest.mark.parametrize(("authorization", "detail"), [
    (None, "send Authorization"), (b"Bearer nope", "unknown token"),
    (b"Basic a-secret", "send Authorization")])
def test_a_body_from_an_unknown_caller_is_refused_before_it_is_read(authorization, detail):
    guard = BodyGuard(_app, {"a-secret": "admin"}, _no_session, upload_limit=1 << 30, limit=1 << 30)
    headers = [(b"content-length", b"57000000")]
    if authorization is not None:
        headers.append((b"authorization", authorization))
    status, response_headers, problem = _call(guard, headers)
    assert status == 401 and (b"www-authenticate", b"Bearer") in response_headers
    assert problem["status"] == 401 and detail in problem["detail"]


def test_a_chunked_body_counts_as_a_body():
    guard = BodyGuard(_app, {"a-secret": "admin"}, _no_session, upload_limit=1 << 30, limit=1 << 30)
    assert _call(guard, [(b"transfer-encoding", b"chunked")])[0] == 401


def test_without_tokens_nobody_is_asked_for_one_and_only_the_size_counts():
    guard = BodyGuard(_app, {}, _no_session, upload_limit=1000, limit=100)
    assert _call(guard, [(b"content-length", b"101")])[0] == 413
    assert _call(guard, [(b"content-length", b"1001")], path="/v1/extractions")[0] == 413


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("guard"), workers=0, tokens=TOKENS,
                        max_body_bytes=1 << 20, max_request_bytes=64 * 1024)
    with TestClient(create_app(settings)) as client:
        yield client


def test_the_limits_of_uploads_and_of_other_routes(secured):
    admin = {"authorization": "Bearer a-secret", "content-type": "application/json"}
    big = b"[" + b"0," * 50_000 + b"0]"  # 100 kB: over the request limit, under the upload one
    r = secured.post("/v1/jobs", content=big, headers=admin)
    assert r.status_code == 413 and r.json()["detail"] == "the body exceeds 65536 bytes"
    r = secured.post("/v1/extractions", content=big, headers=admin)
    assert r.status_code == 422  # read, and refused for what it holds
    r = secured.post("/v1/extractions", content=b" " * (2 << 20), headers=admin)
    assert r.status_code == 413


def test_a_token_of_the_service_still_reaches_the_routes_rules(secured):
    student = {"authorization": "Bearer s-secret"}
    # Known, so the body is read, and the route's own rule answers: students run no jobs.
    assert secured.post("/v1/jobs", json={}, headers=student).status_code == 403
    assert secured.post("/v1/jobs", json={}, headers={"authorization": "Bearer x"}
                        ).status_code == 401
    # No body: the route decides, as ever (health needs no token).
    assert secured.get("/healthz").status_code == 200
