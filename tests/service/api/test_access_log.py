"""``?access_token=`` never reaches a log line or a forwarded URL."""

from __future__ import annotations

import logging
import time
from types import SimpleNamespace

import httpx
from starlette.requests import Request
from support import kill_all, start_service

from service.api.access_log import HideTokens, hide_tokens
from service.api.forwarding import Forwarder
from service.live.transport import free_port

SECRET = "s3cret-token-value"


def test_the_filter_hides_the_token_in_uvicorns_access_record():
    record = logging.LogRecord(
        "uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5000", "GET", f"/v1/sessions/x/events?access_token={SECRET}&a=1", "1.1",
         200), None)
    assert HideTokens().filter(record)
    line = record.getMessage()
    assert SECRET not in line and "access_token=***&a=1" in line
    assert hide_tokens("/v1/teeth?limit=5") == "/v1/teeth?limit=5"


def test_a_percent_encoded_key_is_the_same_key_and_is_hidden_too():
    # Starlette reads access%5Ftoken as access_token, and takes the token.
    for key in ("access%5Ftoken", "ACCESS_TOKEN", "access%5ftoken", "%61ccess_token"):
        line = hide_tokens(f"/v1/sessions/x/events?limit=5&{key}={SECRET}")
        assert SECRET not in line and line.endswith(f"&{key}=***")
    assert hide_tokens(f"/v1/x?not_access_token={SECRET}").endswith(SECRET)


def test_a_forwarded_request_carries_the_token_as_a_header():
    request = Request({"type": "http", "method": "GET", "path": "/v1/sessions/x/events",
                       "query_string": f"access_token={SECRET}&limit=5".encode(),
                       "headers": [(b"last-event-id", b"7")]})
    forwarder = Forwarder("this-instance")
    url, headers = forwarder._target(request, SimpleNamespace(api_url="http://10.0.0.2:8000"))
    assert url == "http://10.0.0.2:8000/v1/sessions/x/events?limit=5"
    assert headers["authorization"] == f"Bearer {SECRET}"
    assert headers["last-event-id"] == "7"


def test_the_running_services_access_log_holds_no_token(tmp_path):
    port = free_port()
    log_path = tmp_path / "service.log"
    with open(log_path, "w") as log:
        service = start_service(tmp_path, port, workers=0, zenoh_port=free_port(), log=log,
                                args=("--log-level", "info"))
    try:
        r = httpx.get(f"http://127.0.0.1:{port}/v1/sessions/nope/events",
                      params={"access_token": SECRET}, timeout=10)
        assert r.status_code == 404
        deadline = time.monotonic() + 10
        while "/v1/sessions/nope/events" not in log_path.read_text() \
                and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        kill_all(service)
    text = log_path.read_text()
    assert "/v1/sessions/nope/events?access_token=***" in text
    assert SECRET not in text
