"""What a request must be before its body is read: from a known caller, and small.

Reading a body costs memory and time before any route runs, so two things are decided
from the headers alone, as an ASGI middleware:

- with tokens configured, a request that carries a body must bear a token the service
  knows: one of ``MDSSB_TOKENS`` or a live session's (401 otherwise); what that caller
  may do is then the route's to say;
- a body may be at most ``upload_limit`` bytes on ``POST /v1/extractions`` and
  ``limit`` bytes elsewhere (413 otherwise), checked on the declared length and again
  as the body arrives.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from starlette.concurrency import run_in_threadpool

from service.api.errors import PROBLEM

#: The routes that take recordings: the only ones with the upload limit.
UPLOADS = (("POST", "/v1/extractions"),)


class BodyGuard:
    """Refuse a body from an unknown caller (401) or over its limit (413) unread.

    Parameters
    ----------
    app
        The ASGI application behind it.
    token_roles : dict
        ``Settings.token_roles``; empty: no tokens, nobody is asked for one.
    session_token : callable
        Whether a token is a live session's (a database read, run off the event loop);
        asked only for a token that is not one of ``token_roles``.
    upload_limit, limit : int
        Bytes a body may have on an upload route, and on any other.
    """

    def __init__(self, app, token_roles: dict[str, str], session_token: Callable[[str], bool],
                 upload_limit: int, limit: int):
        self.app, self.token_roles, self.session_token = app, token_roles, session_token
        self.upload_limit, self.limit = upload_limit, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers", []))
        declared = headers.get(b"content-length")
        has_body = b"transfer-encoding" in headers or (
            declared is not None and declared != b"0")
        if has_body and self.token_roles:
            problem = await self._unknown_caller(headers.get(b"authorization", b""))
            if problem is not None:
                return await _answer(send, 401, "Unauthorized", problem,
                                     [(b"www-authenticate", b"Bearer")])
        limit = (self.upload_limit if (scope["method"], scope["path"]) in UPLOADS
                 else self.limit)
        if declared is not None and declared.isdigit() and int(declared) > limit:
            return await _too_large(send, limit)
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise _TooLarge
            return message

        try:
            await self.app(scope, limited, send)
        except _TooLarge:
            await _too_large(send, limit)

    async def _unknown_caller(self, authorization: bytes) -> str | None:
        """Why the caller is not one a body is taken from, or None when it is."""
        scheme, _, token = authorization.decode("latin-1").partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            return "send Authorization: Bearer <token>"
        if token in self.token_roles or await run_in_threadpool(self.session_token, token):
            return None
        return "unknown token"


async def _too_large(send, limit: int) -> None:
    await _answer(send, 413, "Content too large", f"the body exceeds {limit} bytes")


async def _answer(send, status: int, title: str, detail: str, headers=()) -> None:
    body = json.dumps({"type": "about:blank", "title": title, "status": status,
                       "detail": detail, "instance": None, "errors": []}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", PROBLEM.encode()),
                            (b"content-length", str(len(body)).encode()), *headers]})
    await send({"type": "http.response.body", "body": body})


class _TooLarge(Exception):
    pass
