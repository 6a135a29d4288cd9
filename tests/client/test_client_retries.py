"""Retries: connection errors, lost answers, 429 with Retry-After, 5xx."""

from __future__ import annotations

import time
import uuid

import httpx
import pytest
from fault_proxy import FaultProxy
from mdssb_client import Client, ConnectionFailed, RateLimited, ServerError
from sdk_support import upload

from mdssb import synthetic
from service.live.transport import free_port


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(12, seed=5, duration_s=5)


def test_a_closed_port_raises_connection_failed_after_the_retries():
    closed = free_port()  # nobody listens there
    with Client(f"http://127.0.0.1:{closed}", retries=2, backoff=0.1) as c:
        started = time.monotonic()
        with pytest.raises(ConnectionFailed) as caught:
            c.health()
        elapsed = time.monotonic() - started
        assert caught.value.attempts == 3 and caught.value.status is None
        assert isinstance(caught.value.__cause__, httpx.ConnectError)
        assert 0.1 + 0.2 <= elapsed < 5  # the backoff doubles: 0.1 s, then 0.2 s
        # A connection that was refused never carried the request: even a call that is
        # not safe to repeat is retried.
        with pytest.raises(ConnectionFailed) as ending:
            c.end_session("some-session")
        assert ending.value.attempts == 3
    with Client(f"http://127.0.0.1:{closed}", retries=0) as c, \
            pytest.raises(ConnectionFailed) as once:
        c.teeth()
    assert once.value.attempts == 1


def test_a_lost_answer_is_retried_with_the_same_key_and_stores_one_extraction(
        service, client, recording):
    operator = f"lost-{uuid.uuid4().hex[:6]}"
    with FaultProxy(service.port, ["drop", "drop"]) as proxy, \
            Client(proxy.url, retries=3, backoff=0.05) as flaky:
        stored = upload(flaky, recording, operator=operator)
        posts = [(line, key) for line, key, _ in proxy.seen if line.startswith("POST")]
    assert len(posts) == 3 and posts[0][1] and {key for _, key in posts} == {posts[0][1]}
    # The first attempt stored it; the later ones were answered with what it stored.
    assert [e.id for e in client.extractions(operator=operator)] == [stored.id]


def test_a_lost_answer_to_a_call_that_is_not_safe_to_repeat_is_not_resent(
        service, client, recording):
    stored = upload(client, recording, operator="delete-once")
    with FaultProxy(service.port, ["drop"]) as proxy, \
            Client(proxy.url, retries=3, backoff=0.05) as flaky:
        with pytest.raises(ConnectionFailed) as caught:
            flaky.delete_extraction(stored.id)
        assert caught.value.attempts == 1 and len(proxy.seen) == 1
    assert not list(client.extractions(operator="delete-once"))


def test_429_honours_retry_after(service):
    with FaultProxy(service.port, ["429"]) as proxy, \
            Client(proxy.url, retries=2, backoff=0.01) as c:
        started = time.monotonic()
        assert c.tooth(21).fdi == 21
        assert time.monotonic() - started >= 1.0  # Retry-After: 1, not the 0.01 s backoff
        assert [fault for _, _, fault in proxy.seen] == ["429", None]
    with FaultProxy(service.port, ["429"] * 3) as proxy, \
            Client(proxy.url, retries=0) as c, pytest.raises(RateLimited) as caught:
        c.tooth(21)
    assert caught.value.status == 429 and caught.value.problem["detail"] == "injected 429"


def test_5xx_is_retried_then_raises_server_error(service, library_id):
    with FaultProxy(service.port, ["503", "503"]) as proxy, \
            Client(proxy.url, retries=2, backoff=0.05) as c:
        assert c.library(library_id).id == library_id
        assert [fault for _, _, fault in proxy.seen] == ["503", "503", None]
    with FaultProxy(service.port, ["503"] * 5) as proxy, \
            Client(proxy.url, retries=2, backoff=0.05) as c:
        with pytest.raises(ServerError) as caught:
            c.prevalence(library_id)
        assert caught.value.status == 503 and caught.value.attempts == 3
        assert caught.value.problem["title"] == "Service Unavailable"
        assert len(proxy.seen) == 3
