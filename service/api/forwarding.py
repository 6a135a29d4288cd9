"""Requests for live sessions that another instance labels, sent on to that instance.

Every instance answers for every session (see `service.live.ownership`): a request for
one that another live instance owns is forwarded to the owner once, and its answer,
or its event stream, is passed back as it came.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack, asynccontextmanager
from urllib.parse import urlencode

import httpx
from fastapi import Request, Response
from fastapi.sse import ServerSentEvent

from service import clock
from service.api.errors import Problem
from service.live.ownership import LEASE_S, OwnedElsewhere
from service.store.models import ServiceInstance

log = logging.getLogger("mdssb.instances")

#: Set on a forwarded request: the instance it reaches must answer it itself.
FORWARDED_BY = "X-MDSSB-Forwarded-By"
#: The request headers a forwarded request keeps (its body, if any, is JSON: `start`).
_PASSED_ON = ("authorization", "last-event-id", "accept")
#: And those of a session start placed on a labelling process.
_PASSED_ON_START = ("idempotency-key",)
#: The answer's headers passed back besides its content type.
_PASSED_BACK = ("retry-after", "www-authenticate", "idempotent-replayed")
# Connecting is quick or the owner is gone; ending a session labels what is left.
_TIMEOUT = httpx.Timeout(15.0, connect=2.0)
# A listing waits this long for another instance's glances, then answers without them.
_GLANCE_TIMEOUT = httpx.Timeout(2.0)
# An event stream is quiet between events, but FastAPI sends a ping every 15 s.
_STREAM_TIMEOUT = httpx.Timeout(15.0, connect=2.0, read=60.0)


class Forwarder:
    """Requests for sessions that other instances own, sent on to the owner.

    Parameters
    ----------
    name : str
        This instance's name, sent along so that a request is forwarded once at most.
    processes : LabellingProcesses, optional
        This instance's labelling processes: one that does not answer is dead or
        starting, which its instance sees within a second (not a lease).
    """

    def __init__(self, name: str, processes=None):
        self.name, self.processes = name, processes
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
            raise self._unreachable(owner, e) from None
        return _passed_back(answer)

    def glances(self, request: Request, owners: list[ServiceInstance]) -> dict[str, dict]:
        """Session id -> glance of the active sessions that ``owners`` label, from each
        one's answer to the listing ``request`` (one database: the same page). An owner
        that does not answer within `_GLANCE_TIMEOUT` leaves its sessions without."""
        out = {}
        for owner in owners:
            url, headers = self._target(request, owner)
            try:
                answer = self._client.get(url, headers=headers, timeout=_GLANCE_TIMEOUT)
                answer.raise_for_status()
                items = answer.json()["items"]
            except (httpx.HTTPError, ValueError, KeyError, TypeError) as e:
                log.warning("no glance from instance %s: %s", owner.name, e)
                continue
            out.update({item["id"]: item["glance"] for item in items
                        if isinstance(item, dict) and item.get("glance") is not None})
        return out

    def start(self, request: Request, instance: ServiceInstance, body: bytes) -> Response:
        """The answer of ``instance`` to the session start ``request``, whose JSON body
        is ``body`` (`service.api.placement`); raises httpx.HTTPError if it does not
        answer."""
        url, headers = self._target(request, instance)
        headers.update({k: request.headers[k] for k in _PASSED_ON_START
                        if k in request.headers})
        headers["content-type"] = "application/json"
        return _passed_back(self._client.post(url, headers=headers, content=body))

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
                raise self._unreachable(owner, e) from None
            if answer.status_code != 200:
                raise _as_problem(owner, answer.status_code, await answer.aread())
            yield _relay_events(owner, answer)

    def _unreachable(self, owner: ServiceInstance, error: Exception) -> Problem:
        mine = self.processes is not None and owner.name in self.processes.names
        return _unreachable(owner, error, soon=mine)

    def _owner(self, request: Request, moved: OwnedElsewhere) -> ServiceInstance:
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

    def _target(self, request: Request, owner: ServiceInstance) -> tuple[str, dict]:
        headers = {k: request.headers[k] for k in _PASSED_ON if k in request.headers}
        # A token given in the query goes on as a header: URLs are logged, headers not.
        query = [(k, v) for k, v in request.query_params.multi_items() if k != "access_token"]
        token = request.query_params.get("access_token")
        if token and "authorization" not in headers:
            headers["authorization"] = f"Bearer {token}"
        url = owner.api_url + request.url.path
        if query:
            url += "?" + urlencode(query)
        return url, {**headers, FORWARDED_BY: self.name}


def _passed_back(answer: httpx.Response) -> Response:
    headers = {k: answer.headers[k] for k in _PASSED_BACK if k in answer.headers}
    return Response(answer.content, status_code=answer.status_code, headers=headers,
                    media_type=answer.headers.get("content-type"))


def _unreachable(owner: ServiceInstance, error: Exception, soon: bool) -> Problem:
    """503: the owner does not answer. ``soon``: it is a labelling process of this
    instance, which deletes the row of a dead one within a second; else the session
    can be taken once the owner's lease has run out."""
    if soon:
        when, retry_after = "once this instance has replaced it (a second)", 1
    else:
        age = (clock.now() - owner.heartbeat_at).total_seconds()
        when = f"once its heartbeat is {LEASE_S:g} s old"
        retry_after = max(1, math.ceil(LEASE_S - age))
    return Problem(
        503, "Service unavailable",
        f"instance {owner.name} labels this session but does not answer at "
        f"{owner.api_url} ({type(error).__name__}: {error}); {when} another instance "
        "takes the session over. If it stays unanswered, check that instance's "
        "MDSSB_ADVERTISE_URL.",
        headers={"Retry-After": str(retry_after)})


def _as_problem(owner: ServiceInstance, status: int, body: bytes) -> Problem:
    """The owner's error answer as this instance's (its problem details, kept)."""
    try:
        problem = json.loads(body)
        return Problem(status, problem["title"], problem.get("detail"),
                       problem.get("errors") or [])
    except (ValueError, KeyError, TypeError):
        return Problem(502, "Bad gateway",
                       f"instance {owner.name} answered {status} to a forwarded request")


async def _relay_events(owner: ServiceInstance, answer: httpx.Response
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
