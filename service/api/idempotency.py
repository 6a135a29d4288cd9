"""``Idempotency-Key``: a retried POST gets the first answer instead of a second effect."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable

from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.api.errors import Problem
from service.store import queries


def fingerprint(*parts: bytes) -> str:
    """What a retry must repeat exactly for its key to be replayed."""
    return hashlib.sha256(b"\0".join(parts)).hexdigest()


def replay(session: Session, key: str | None, route: str, print_: str,
           still_there: Callable[[dict], bool] | None = None) -> JSONResponse | None:
    """The stored answer to an earlier request with this key, or None for a new key.

    ``still_there`` tells whether what the first request created still exists: a key
    whose creation was deleted since is forgotten, so sending the same thing again
    creates it again instead of answering with an id that is gone.

    Raises
    ------
    Problem
        409 when the key was used with a different request.
    """
    if not key:
        return None
    stored = queries.find_idempotent(session, key, route)
    if stored is None:
        return None
    if stored.fingerprint != print_:
        raise Problem(409, "Conflict", "this Idempotency-Key was used for a different request",
                      [{"field": "Idempotency-Key", "detail": "reused with another body"}])
    body = json.loads(stored.body)
    if still_there is not None and not still_there(body):
        session.delete(stored)
        session.flush()
        return None
    return JSONResponse(body, status_code=stored.status_code,
                        headers={"Idempotent-Replayed": "true"})


def respond(session: Session, key: str | None, route: str, print_: str, status: int,
            body: dict) -> JSONResponse:
    """Answer ``body`` and remember it under ``key`` in the same transaction."""
    if key:
        try:
            with session.begin_nested():
                queries.save_idempotent(session, key, route, print_, status, json.dumps(body))
        except IntegrityError:
            # A concurrent retry with the same key won: drop this one, answer what it stored.
            session.rollback()
            answer = replay(session, key, route, print_)
            if answer is not None:
                return answer
            raise
    return JSONResponse(body, status_code=status)
