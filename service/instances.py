"""Several service instances on one database (docs/operations.md, "Several instances").

Every `mdssb serve` process is an *instance*: a row of ``instances`` naming the URL the
other instances reach it at and the Zenoh endpoints its rigs connect to, heartbeated
every `HEARTBEAT_S`. An active live session is labelled by one instance, its owner
(``live_sessions.instance``):

- a request for a session that another live instance owns is forwarded to that
  instance (`Forwarder`), so every instance answers for every session;
- an instance whose heartbeat is older than `LEASE_S`, or that left no row, is gone:
  the first instance that needs one of its sessions takes it over with one conditional
  UPDATE (`queries.take_over_session`) and rebuilds it from the stored samples.

Liveness compares each instance's own clock with the reader's, as the job lease does:
keep the clocks of the hosts synchronised (NTP).
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import threading
import uuid
from collections.abc import AsyncIterator, Callable
from contextlib import AsyncExitStack, asynccontextmanager
from datetime import UTC, datetime, timedelta

import httpx
from fastapi import Request, Response
from fastapi.sse import ServerSentEvent

from . import queries
from .db import transaction
from .errors import Problem
from .models import Instance

log = logging.getLogger("mdssb.instances")

#: An instance whose heartbeat is older than this is gone; its sessions can be taken.
LEASE_S = 10.0
HEARTBEAT_S = 2.0
#: Set on a forwarded request: the instance it reaches must answer it itself.
FORWARDED_BY = "X-MDSSB-Forwarded-By"
#: The request headers a forwarded request keeps (the routes forwarded take no body).
_PASSED_ON = ("authorization", "last-event-id", "accept")
#: The answer's headers passed back besides its content type.
_PASSED_BACK = ("retry-after", "www-authenticate")
# Connecting is quick or the owner is gone; ending a session labels what is left.
_TIMEOUT = httpx.Timeout(15.0, connect=2.0)
# An event stream is quiet between events, but FastAPI sends a ping every 15 s.
_STREAM_TIMEOUT = httpx.Timeout(15.0, connect=2.0, read=60.0)


def _now() -> datetime:
    return datetime.now(UTC)


def new_name() -> str:
    """A name no other process has: host, process id, and a random part (pids recur)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def is_alive(row: Instance | None, now: datetime | None = None) -> bool:
    """Whether ``row`` heartbeated within the lease."""
    return row is not None and row.heartbeat_at > (now or _now()) - timedelta(seconds=LEASE_S)


def live_owner(db, name: str | None, me: str) -> Instance | None:
    """The instance ``name`` if it is another one and alive, else None (no row, a stale
    heartbeat, or a session made before instances were recorded: ``name`` None)."""
    if name is None or name == me:
        return None
    row = queries.get_instance(db, name)
    return row if is_alive(row) else None


def live_instance_names(db) -> set[str]:
    return queries.live_instance_names(db, _now() - timedelta(seconds=LEASE_S))


class OwnedElsewhere(Exception):
    """The session is labelled by another live instance, ``owner``.

    ``owner`` is None when the session changed hands while this instance worked on it;
    the request can then be sent again.
    """

    def __init__(self, session_id: str, owner: Instance | None):
        where = f"instance {owner.name}" if owner is not None else "another instance"
        super().__init__(f"session {session_id} is labelled by {where}")
        self.session_id, self.owner = session_id, owner


class Presence:
    """This process's row in ``instances``: added at start, heartbeated, deleted at stop.

    Parameters
    ----------
    sessions : sessionmaker
    name : str
        This instance's name (`new_name`).
    api_url : str
        Where the other instances reach this one (``Settings.api_url``).
    on_beat : callable, optional
        Called on the heartbeat thread after each heartbeat.
    """

    def __init__(self, sessions, name: str, api_url: str,
                 on_beat: Callable[[], None] | None = None):
        self.db, self.name, self.api_url, self.on_beat = sessions, name, api_url, on_beat
        self.endpoints: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, endpoints: list[str]) -> None:
        """Register, clearing the rows of instances that are gone, and start heartbeating."""
        self.endpoints = list(endpoints)
        now = _now()
        with transaction(self.db) as db:
            cleared = queries.clear_instances(db, self.api_url,
                                              now - timedelta(seconds=LEASE_S))
            queries.add_instance(db, self.name, self.api_url, self.endpoints, now)
        for row in cleared:
            if row.api_url == self.api_url and is_alive(row, now):
                # Either a killed process at this address, or the address is shared.
                log.warning("instance %s had heartbeated at %s, the advertise URL of this "
                            "one; if it still runs, give each instance its own "
                            "MDSSB_ADVERTISE_URL", row.name, self.api_url)
        self._thread = threading.Thread(target=self._run, name="mdssb-instance-heartbeat",
                                        daemon=True)
        self._thread.start()
        log.info("instance %s at %s, Zenoh %s", self.name, self.api_url, self.endpoints)

    def beat(self) -> None:
        with transaction(self.db) as db:
            if not queries.heartbeat_instance(db, self.name, _now()):
                # Cleared by an instance starting meanwhile: this heartbeat was late, or
                # that instance was given this one's advertise URL.
                log.warning("the row of instance %s (at %s) was gone; registering again",
                            self.name, self.api_url)
                queries.add_instance(db, self.name, self.api_url, self.endpoints, _now())
        if self.on_beat is not None:
            self.on_beat()

    def _run(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self.beat()
            except Exception:  # the database may be briefly away; the lease allows for it
                log.exception("instance heartbeat failed")

    def stop(self) -> None:
        """Stop heartbeating and delete the row: this instance's sessions can be taken
        over at once."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        with transaction(self.db) as db:
            queries.delete_instance(db, self.name)


class Forwarder:
    """Requests for sessions that other instances own, sent on to the owner.

    Parameters
    ----------
    name : str
        This instance's name, sent along so that a request is forwarded once at most.
    """

    def __init__(self, name: str):
        self.name = name
        self._client = httpx.Client(timeout=_TIMEOUT, follow_redirects=False)
        self._async = httpx.AsyncClient(timeout=_STREAM_TIMEOUT, follow_redirects=False)

    async def aclose(self) -> None:
        self._client.close()
        await self._async.aclose()

    def send(self, request: Request, moved: OwnedElsewhere) -> Response:
        """The owner's answer to ``request``: its status, body and content type."""
        owner = self._owner(request, moved)
        url, headers = self._target(request, owner)
        try:
            answer = self._client.request(request.method, url, headers=headers)
        except httpx.HTTPError as e:
            raise _unreachable(owner, e) from None
        headers = {k: answer.headers[k] for k in _PASSED_BACK if k in answer.headers}
        return Response(answer.content, status_code=answer.status_code, headers=headers,
                        media_type=answer.headers.get("content-type"))

    @asynccontextmanager
    async def events(self, request: Request, moved: OwnedElsewhere
                     ) -> AsyncIterator[AsyncIterator[ServerSentEvent]]:
        """The owner's event stream, event by event; an error answer is raised as the
        owner's problem before anything is streamed."""
        owner = self._owner(request, moved)
        url, headers = self._target(request, owner)
        async with AsyncExitStack() as stack:
            try:
                answer = await stack.enter_async_context(
                    self._async.stream("GET", url, headers=headers))
            except httpx.HTTPError as e:
                raise _unreachable(owner, e) from None
            if answer.status_code != 200:
                raise _as_problem(owner, answer.status_code, await answer.aread())
            yield _relay_events(owner, answer)

    def _owner(self, request: Request, moved: OwnedElsewhere) -> Instance:
        if moved.owner is None:
            raise Problem(503, "Service unavailable", f"{moved}; send the request again",
                          headers={"Retry-After": "1"})
        if request.headers.get(FORWARDED_BY):
            # Forwarding on would loop if the owner's advertise URL leads back here.
            raise Problem(502, "Bad gateway",
                          f"{request.headers[FORWARDED_BY]} forwarded this request to "
                          f"{moved.owner.api_url}, the advertise URL of {moved.owner.name}, "
                          f"but it reached {self.name}: give each instance its own, "
                          "reachable MDSSB_ADVERTISE_URL")
        return moved.owner

    def _target(self, request: Request, owner: Instance) -> tuple[str, dict]:
        url = owner.api_url + request.url.path
        if request.url.query:
            url += "?" + request.url.query
        headers = {k: request.headers[k] for k in _PASSED_ON if k in request.headers}
        return url, {**headers, FORWARDED_BY: self.name}


def _unreachable(owner: Instance, error: Exception) -> Problem:
    age = (_now() - owner.heartbeat_at).total_seconds()
    return Problem(
        503, "Service unavailable",
        f"instance {owner.name} labels this session but does not answer at "
        f"{owner.api_url} ({type(error).__name__}: {error}); once its heartbeat is "
        f"{LEASE_S:g} s old another instance takes the session over. If it stays "
        "unanswered, check that instance's MDSSB_ADVERTISE_URL.",
        headers={"Retry-After": str(max(1, math.ceil(LEASE_S - age)))})


def _as_problem(owner: Instance, status: int, body: bytes) -> Problem:
    """The owner's error answer as this instance's (its problem details, kept)."""
    try:
        problem = json.loads(body)
        return Problem(status, problem["title"], problem.get("detail"),
                       problem.get("errors") or [])
    except (ValueError, KeyError, TypeError):
        return Problem(502, "Bad gateway",
                       f"instance {owner.name} answered {status} to a forwarded request")


async def _relay_events(owner: Instance, answer: httpx.Response
                        ) -> AsyncIterator[ServerSentEvent]:
    """Server-Sent Events read from ``answer``, as they come (comments, pings, dropped)."""
    fields: dict[str, str] = {}
    data: list[str] = []
    try:
        async for line in answer.aiter_lines():
            if line == "":
                if data:
                    yield ServerSentEvent(raw_data="\n".join(data), event=fields.get("event"),
                                          id=fields.get("id"))
                fields, data = {}, []
                continue
            name, _, value = line.partition(":")
            value = value.removeprefix(" ")
            if name == "data":
                data.append(value)
            elif name in ("event", "id"):
                fields[name] = value
    except httpx.HTTPError as e:
        # The owner went away mid-stream: the stream ends here, and a client that
        # reconnects with Last-Event-ID is served by whoever owns the session then.
        log.warning("the event stream from instance %s broke off: %s", owner.name, e)
