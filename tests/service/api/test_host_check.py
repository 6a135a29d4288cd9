"""Without tokens, only requests addressed to loopback from loopback pages are answered:
a web page the teacher visits cannot reach the admin API by DNS rebinding (issue 13)."""

from __future__ import annotations

import asyncio
import json

import pytest
from fastapi.testclient import TestClient

from service.api.body_guard import LoopbackGuard
from service.app import create_app
from service.settings import Settings

PROBLEM = "application/problem+json"


def call(headers: list[tuple[bytes, bytes]]) -> tuple[int, dict | None]:
    """Drive the middleware alone: its status and problem, or 200 when it let through."""
    sent = []

    async def app(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    async def receive():
        raise AssertionError("the body was read")

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "method": "POST", "path": "/v1/jobs", "headers": headers}
    asyncio.run(LoopbackGuard(app)(scope, receive, send))
    body = sent[1]["body"]
    return sent[0]["status"], json.loads(body) if body else None


@pytest.mark.parametrize("host", [
    b"localhost", b"localhost:8000", b"LOCALHOST:8000", b"127.0.0.1", b"127.0.0.1:8000",
    b"127.3.4.5:80", b"[::1]", b"[::1]:8000"])
def test_loopback_hosts_are_served(host):
    assert call([(b"host", host)]) == (200, None)


@pytest.mark.parametrize("host", [
    b"attacker.example", b"attacker.example:8000", b"localhost.attacker.example",
    b"127.0.0.1.nip.io:8000", b"10.0.0.5:8000", b"[::2]:8000", b"0.0.0.0:8000",
    b"localhost:80:80", b"localhost:http", b"[::1", b"", b"testserver"])
def test_any_other_host_is_refused_naming_the_header(host):
    status, problem = call([(b"host", host)])
    assert status == 403 and problem["errors"][0]["field"] == "Host", problem
    assert "loopback" in problem["detail"]


def test_no_host_and_two_hosts_are_refused():
    assert call([])[0] == 403
    assert call([(b"host", b"localhost"), (b"host", b"attacker.example")])[0] == 403


@pytest.mark.parametrize("origin", [
    b"http://localhost:5173", b"http://127.0.0.1:8000", b"https://localhost",
    b"http://[::1]:3000"])
def test_loopback_origins_are_served(origin):
    assert call([(b"host", b"127.0.0.1:8000"), (b"origin", origin)]) == (200, None)


@pytest.mark.parametrize("origin", [
    b"http://attacker.example", b"https://attacker.example:8000", b"null",
    b"http://localhost.attacker.example", b"file://", b"ftp://localhost", b""])
def test_any_other_origin_is_refused_naming_the_header(origin):
    status, problem = call([(b"host", b"127.0.0.1:8000"), (b"origin", origin)])
    assert status == 403 and problem["errors"][0]["field"] == "Origin", problem


@pytest.fixture(scope="module")
def open_app(tmp_path_factory):
    # Starlette's TestClient says Host: testserver unless told otherwise.
    return create_app(settings_for(tmp_path_factory.mktemp("open")))


def settings_for(folder, tokens: str = "") -> Settings:
    return Settings(data_dir=folder, workers=0, tokens=tokens)


def test_the_service_without_tokens_refuses_a_rebound_name(open_app):
    with TestClient(open_app) as client:
        r = client.get("/v1/teeth")
        assert r.status_code == 403 and r.headers["content-type"] == PROBLEM
        assert r.json()["errors"] == [{"field": "Host", "detail": r.json()["errors"][0]["detail"]}]
        r = client.post("/v1/jobs", json={}, headers={"host": "attacker.example:8000"})
        assert r.status_code == 403
    with TestClient(open_app, base_url="http://127.0.0.1:8000") as client:
        assert client.get("/v1/teeth").status_code == 200
        assert client.get("/v1/teeth", headers={"host": "localhost:8000"}).status_code == 200
        r = client.get("/v1/teeth", headers={"origin": "http://attacker.example"})
        assert r.status_code == 403 and r.json()["errors"][0]["field"] == "Origin"
        assert client.get("/v1/teeth", headers={"origin": "http://localhost:5173"}
                          ).status_code == 200


def test_with_tokens_any_host_is_served(tmp_path):
    with TestClient(create_app(settings_for(tmp_path, "admin:a-secret"))) as client:
        r = client.get("/v1/teeth", headers={"authorization": "Bearer a-secret",
                                             "host": "mdssb.example.org",
                                             "origin": "https://teaching.example.org"})
        assert r.status_code == 200
