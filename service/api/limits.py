"""Per-caller limits of the live session routes (docs/live.md, "Limits").

- Active sessions (``MDSSB_MAX_SESSIONS_PER_STUDENT``, ``..._PER_TEACHER``) are counted
  in the database when a session starts (`check_session_start`), so the limit holds
  across instances; a repeated start with the same ``Idempotency-Key`` is answered
  before it and counts nothing.
- The sessions one instance labels (``MDSSB_LIVE_MAX_SESSIONS``, and its live path's
  measured load: `LiveBridge.admit`) bound every caller's starts together: past them a
  start is 503 with ``Retry-After`` (`check_capacity`), and the sessions already
  labelled keep every sample.
- Open event streams (``MDSSB_MAX_STREAMS_PER_STUDENT``, ``..._PER_TEACHER``) are
  counted in memory, per instance (`StreamSlots`): a slot is taken before the stream
  starts and given back when it ends, however it ends (the session ended, the client
  went away).

A caller is its bearer token: a student token, a session's own token (a student's limits
too), an admin or researcher token (a teacher's); without ``MDSSB_TOKENS`` every caller
is the one admin. Over a limit the answer is 429, a problem naming the setting, with
``Retry-After``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy.orm import Session

from service.api.deps import SESSION, STUDENT, Caller
from service.api.errors import PROBLEM, Problem, ProblemDetails
from service.live.bridge import Admission
from service.store import queries

#: ``Retry-After`` of a refused event stream. A slot frees the moment one of the
#: caller's streams closes, which the service cannot foresee; a retry is one request.
STREAM_RETRY_AFTER_S = 5


def _retry_later(status: int, description: str, retry_after: str) -> dict:
    """OpenAPI description of a problem answer that carries ``Retry-After``."""
    return {status: {
        "model": ProblemDetails, "description": description,
        "headers": {"Retry-After": {"description": retry_after,
                                    "schema": {"type": "integer", "minimum": 1}}},
        "content": {PROBLEM: {"schema": {"$ref": "#/components/schemas/ProblemDetails"}}}}}


#: OpenAPI description of the answer of a route over a per-caller limit.
TOO_MANY = _retry_later(429, "Over a per-caller limit (docs/live.md, Limits); the problem "
                             "names the setting", "seconds before a slot may be free")
#: OpenAPI description of a start refused because the instance is full.
FULL = _retry_later(503, "This instance labels as many live sessions as it can "
                         "(docs/live.md, Admission); retry after Retry-After, here or on "
                         "another instance", "seconds before asking again")


def _kind(caller: Caller) -> str:
    return "student" if caller.role in (STUDENT, SESSION) else "teacher"


def _who(caller: Caller) -> str:
    return f"this {caller.role} token" if caller.token_hash else "a service without tokens"


def _too_many(setting: str, detail: str, retry_after: float) -> Problem:
    detail = f"{detail} (MDSSB_{setting.upper()})"
    return Problem(429, "Too many requests", detail, [{"field": setting, "detail": detail}],
                   headers={"Retry-After": str(max(1, math.ceil(retry_after)))})


def check_session_start(db: Session, settings, bridge, caller: Caller) -> None:
    """429 when ``caller`` has as many active sessions as it may; call it in the unit of
    work that adds the session, which then holds the caller's starts (see
    `queries.lock_session_starts`).

    ``Retry-After`` is the time until the first of the caller's sessions ends by itself
    should no sample come (`LiveBridge.idle_left`): exact for an abandoned session this
    instance labels, ``MDSSB_SESSION_IDLE_S`` at most otherwise. Ending a session frees
    its slot at once.
    """
    setting = f"max_sessions_per_{_kind(caller)}"
    limit = getattr(settings, setting)
    queries.lock_session_starts(db, caller.token_hash)
    active = queries.active_live_sessions_of(db, caller.token_hash)
    if len(active) >= limit:
        raise _too_many(setting, f"{_who(caller)} has {len(active)} active sessions, the "
                        f"most it may have at once; end one, or one ends by itself after "
                        f"{settings.session_idle_s:g} s without a sample",
                        bridge.idle_left(active))


def check_capacity(bridge) -> None:
    """503 with ``Retry-After`` when the instance cannot label one more session
    (`LiveBridge.admit`); the problem names the setting that bounds it, or ``live`` for
    a measured load."""
    try:
        bridge.admit()
    except Admission as full:
        field = full.setting or "live"
        raise Problem(503, "Service unavailable", full.reason,
                      [{"field": field, "detail": full.reason}],
                      headers={"Retry-After": str(max(1, math.ceil(full.retry_after)))}
                      ) from None


def _stream_key(caller: Caller) -> str:
    """Whose slots a stream takes: a session token's are its session's, since a repeated
    start (`Idempotency-Key`) hands out a new token for the same session each time."""
    if caller.role == SESSION:
        return f"session:{caller.session_id}"
    return caller.token_hash or ""


class StreamSlots:
    """The event streams open on this instance, per caller token."""

    def __init__(self):
        self._lock = threading.Lock()
        self._held: dict[str, int] = {}

    def held(self, key: str) -> int:
        """Streams open for a caller: ``key`` is its token's hash, or ``session:<id>`` for
        the tokens of a session."""
        with self._lock:
            return self._held.get(key, 0)

    @contextmanager
    def hold(self, caller: Caller, settings) -> Iterator[None]:
        """One slot of ``caller``'s for as long as the block runs; 429 when it holds as
        many as it may."""
        setting = f"max_streams_per_{_kind(caller)}"
        limit, key = getattr(settings, setting), _stream_key(caller)
        with self._lock:
            held = self._held.get(key, 0)
            if held >= limit:
                raise _too_many(setting, f"{_who(caller)} has {held} event streams open on "
                                "this instance, the most it may; close one",
                                STREAM_RETRY_AFTER_S)
            self._held[key] = held + 1
        try:
            yield
        finally:
            with self._lock:
                self._held[key] -= 1
                if not self._held[key]:
                    del self._held[key]
