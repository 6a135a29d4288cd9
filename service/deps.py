"""Dependencies: the database session (committed here), settings, the caller's role."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from .db import transaction
from .errors import Problem
from .settings import Settings


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_session(request: Request) -> Iterator[Session]:
    """A session per request, committed when the route returns, rolled back if it raises."""
    with transaction(request.app.state.sessions,
                     read_only=request.method in ("GET", "HEAD")) as session:
        yield session


def get_role(request: Request) -> str:
    """The caller's role from its bearer token (everyone is admin when no tokens are set;
    the service then serves loopback only)."""
    roles = request.app.state.settings.token_roles
    if not roles:
        return "admin"
    header = request.headers.get("authorization", "")
    scheme, _, token = header.partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise Problem(401, "Unauthorized", "send Authorization: Bearer <token>",
                      headers={"WWW-Authenticate": "Bearer"})
    role = roles.get(token.strip())
    if role is None:
        raise Problem(401, "Unauthorized", "unknown token", headers={"WWW-Authenticate": "Bearer"})
    return role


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
