"""Dependencies: the request's unit of work, short reads, the caller, pagination.

The unit of work (`DbSession`) is committed here when the route returns, and rolled
back if it raises; routes never commit it themselves. A route that must hold no
transaction while it waits (forwarding to another instance, labelling a session to its
end, computing a figure for seconds) reads with `Reads` instead: each read is a unit
of work of its own, ended before the route goes on. What must happen only once the
unit of work is stored is registered with `after_commit`.

Who may call is decided by one scheme: the `Caller` a bearer token identifies, and the
roles a route allows (`Reader`, `Writer`, `AnyCaller`). Listings take `Pagination`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Annotated, TypeVar

from fastapi import Depends, Query, Request
from sqlalchemy.orm import Session

from service.api.errors import Problem
from service.settings import ROLES
from service.store import queries
from service.store.engine import transaction
from service.store.states import SessionState

T = TypeVar("T")
_AFTER_COMMIT = "mdssb_after_commit"

ADMIN, RESEARCHER, STUDENT = ROLES
#: The role of a session-scoped token: good for the one session it was issued with.
SESSION = "session"
TEACHERS = (ADMIN, RESEARCHER)


def get_db(request: Request) -> Iterator[Session]:
    """The request's unit of work: committed when the route returns, rolled back if it
    raises; then what the route left for `after_commit` runs. GET and HEAD read without
    taking SQLite's write lock."""
    with transaction(request.app.state.sessions,
                     read_only=request.method in ("GET", "HEAD")) as session:
        yield session
    for action in session.info.pop(_AFTER_COMMIT, []):
        action()


def after_commit(session: Session, action: Callable[[], None]) -> None:
    """Run ``action`` once the request's unit of work (`get_db`) is committed, and not if
    it is rolled back: for effects that must never precede the rows they refer to.

    Not SQLAlchemy's ``after_commit`` event: that one fires for a savepoint too
    (``begin_nested``, as idempotency uses), before anything is stored.
    """
    session.info.setdefault(_AFTER_COMMIT, []).append(action)


@dataclass(frozen=True)
class Reads:
    """Short read-only units of work, each ended before the route goes on."""

    factory: Callable[[], Session]

    def __call__(self, read: Callable[[Session], T]) -> T:
        with transaction(self.factory, read_only=True) as session:
            return read(session)


def get_reads(request: Request) -> Reads:
    return Reads(request.app.state.sessions)


@dataclass(frozen=True)
class Caller:
    """Who calls, from the bearer token.

    ``role`` is admin, researcher or student (a token of ``MDSSB_TOKENS``, with its
    ``name``; everyone is admin when no tokens are set, and the service then serves
    loopback only) or ``session`` (the token a live session was started with, good for
    that session only, with ``session_id`` naming it; read-only once it has ``ended``).
    """

    role: str
    token_hash: str | None = None
    session_id: str | None = None
    #: The token's name (`Settings.token_names`); None without tokens, or for a session.
    name: str | None = None
    #: A session token whose session has ended: it reads, and writes nothing.
    ended: bool = False

    @property
    def teacher(self) -> bool:
        return self.role in TEACHERS

    @property
    def student_hash(self) -> str | None:
        """A student's token hash: a student sees the experts' extractions and those
        promoted from its own sessions only (`queries.get_extraction`), and no job.
        None for a teacher, who sees everything."""
        return self.token_hash if self.role == STUDENT else None

    def require(self, *roles: str) -> None:
        """403 unless the caller has one of ``roles``."""
        if self.role not in roles:
            raise Problem(403, "Forbidden", f"the {self.role} role may not do this")

    def require_reader_of(self, row) -> None:
        """403 unless the caller may read live session ``row``: a teacher, the session's
        own token, or the student who started it."""
        if self.teacher or (self.role == SESSION and self.session_id == row.id):
            return
        if self.role == STUDENT and row.owner_hash == self.token_hash:
            return
        raise Problem(403, "Forbidden", "this session belongs to someone else")


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def _bearer(request: Request, query_token: bool) -> str:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() == "bearer" and token.strip():
        return token.strip()
    if query_token and request.query_params.get("access_token"):
        return request.query_params["access_token"]
    raise Problem(401, "Unauthorized", "send Authorization: Bearer <token>",
                  headers={"WWW-Authenticate": "Bearer"})


def live_session_of(sessions, hashed: str) -> tuple[str, SessionState] | None:
    """``(id, state)`` of the live session whose token has the hash ``hashed``, or None."""
    with transaction(sessions, read_only=True) as session:
        return queries.live_session_by_token(session, hashed)


def identify(request: Request, session_tokens: bool) -> Caller:
    """The caller of ``request``; ``session_tokens`` also accepts the token of a live
    session (on the session routes), else such a token is unknown."""
    settings = request.app.state.settings
    roles = settings.token_roles
    if not roles:
        return Caller(ADMIN)
    # A browser's EventSource cannot send headers, so the event stream takes ?access_token=.
    token = _bearer(request, query_token=session_tokens
                    and request.url.path.endswith("/events"))
    if token in roles:
        return Caller(roles[token], token_hash(token), name=settings.token_names[token])
    if session_tokens:
        hashed = token_hash(token)
        found = live_session_of(request.app.state.sessions, hashed)
        if found is not None:
            session_id, state = found
            return Caller(SESSION, hashed, session_id, ended=state == SessionState.ENDED)
    raise Problem(401, "Unauthorized", "unknown token", headers={"WWW-Authenticate": "Bearer"})


#: The methods that change nothing: all an ended session's token may still send.
_READS = ("GET", "HEAD")
#: Why anything else from that token is refused (403).
READ_ONLY = "the session has ended: its token only reads"


def allow(*roles: str, session_tokens: bool = False, ended_session_writes: bool = False):
    """A dependency giving the `Caller`, refused with 403 unless it has one of ``roles``.

    The token of an ended session only reads: any other method is a 403, unless
    ``ended_session_writes`` says the route answers it itself (ending a session that has
    ended is a 409 for every caller).
    """

    def check(request: Request) -> Caller:
        caller = identify(request, session_tokens)
        caller.require(*roles)
        if caller.ended and request.method not in _READS and not ended_session_writes:
            raise Problem(403, "Forbidden", READ_ONLY)
        return caller

    return check


def bridge_of(request: Request):
    """This instance's live bridge, or 503 while it is not running."""
    bridge = request.app.state.live
    if bridge is None or not bridge.is_open:
        raise Problem(503, "Service unavailable", "the live bridge (Zenoh) is not running")
    return bridge


@dataclass(frozen=True)
class Paging:
    """Which page of a listing: at most ``limit`` items from ``offset`` on."""

    limit: int
    offset: int


def get_paging(limit: Annotated[int, Query(ge=1, le=1000)] = 100,
               offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0) -> Paging:
    return Paging(limit, offset)


# The unit of work ends with the route function, before the response is sent: a failed
# commit becomes an error response instead of a success that was never stored.
DbSession = Annotated[Session, Depends(get_db, scope="function")]
ShortReads = Annotated[Reads, Depends(get_reads)]
Reader = Annotated[Caller, Depends(allow(ADMIN, RESEARCHER, STUDENT))]
Writer = Annotated[Caller, Depends(allow(*TEACHERS))]
#: Any known caller, a live session's own token included; the route decides the rest.
AnyCaller = Annotated[Caller, Depends(allow(*TEACHERS, STUDENT, SESSION, session_tokens=True))]
#: `AnyCaller` on a route that answers an ended session's token itself, whatever it asks.
EndingCaller = Annotated[Caller, Depends(allow(*TEACHERS, STUDENT, SESSION, session_tokens=True,
                                               ended_session_writes=True))]
Pagination = Annotated[Paging, Depends(get_paging)]
