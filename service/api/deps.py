"""Dependencies: the database session (committed here), settings, the caller's role."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from service.api.errors import Problem
from service.settings import Settings
from service.store import queries
from service.store.engine import transaction


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """A session per request, committed when the route returns, rolled back if it raises."""
    with transaction(request.app.state.sessions,
                     read_only=request.method in ("GET", "HEAD")) as session:
        yield session


def _bearer(request: Request, query_token: bool = False) -> str:
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() == "bearer" and token.strip():
        return token.strip()
    if query_token and request.query_params.get("access_token"):
        return request.query_params["access_token"]
    raise Problem(401, "Unauthorized", "send Authorization: Bearer <token>",
                  headers={"WWW-Authenticate": "Bearer"})


def _unknown_token() -> Problem:
    return Problem(401, "Unauthorized", "unknown token", headers={"WWW-Authenticate": "Bearer"})


def get_role(request: Request) -> str:
    """The caller's role from its bearer token (everyone is admin when no tokens are set;
    the service then serves loopback only)."""
    roles = request.app.state.settings.token_roles
    if not roles:
        return "admin"
    role = roles.get(_bearer(request))
    if role is None:
        raise _unknown_token()
    return role


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass(frozen=True)
class Caller:
    """Who calls a live-session route.

    ``role`` is admin, researcher or student (a token of ``MDSSB_TOKENS``) or
    ``session`` (the token a session was started with, good for that session only).
    """

    role: str
    token_hash: str | None = None
    session_id: str | None = None

    @property
    def teacher(self) -> bool:
        return self.role in ("admin", "researcher")


def get_caller(request: Request) -> Caller:
    roles = request.app.state.settings.token_roles
    if not roles:
        return Caller("admin")
    # A browser's EventSource cannot send headers, so the event stream takes ?access_token=.
    token = _bearer(request, query_token=request.url.path.endswith("/events"))
    if token in roles:
        return Caller(roles[token], token_hash(token))
    hashed = token_hash(token)
    with transaction(request.app.state.sessions, read_only=True) as session:
        session_id = queries.live_session_by_token(session, hashed)
    if session_id is None:
        raise _unknown_token()
    return Caller("session", hashed, session_id)


def require(*allowed: str):
    def check(role: Annotated[str, Depends(get_role)]) -> str:
        if role not in allowed:
            raise Problem(403, "Forbidden", f"the {role} role may not do this")
        return role

    return check


# The session ends with the route function, before the response is sent: a failed
# commit becomes an error response instead of a success that was never stored.
DbSession = Annotated[Session, Depends(get_session, scope="function")]
AppSettings = Annotated[Settings, Depends(get_settings)]
Reader = Annotated[str, Depends(require("admin", "researcher", "student"))]
Writer = Annotated[str, Depends(require("admin", "researcher"))]
AnyCaller = Annotated[Caller, Depends(get_caller)]
