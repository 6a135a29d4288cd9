"""What a request must be before its body is read: from a known caller, and small;
and, without tokens, addressed to loopback.

Reading a body costs memory and time before any route runs, so two things are decided
from the headers alone, as an ASGI middleware (`BodyGuard`):

- with tokens configured, a request that carries a body must bear a token the service
  knows: one of ``MDSSB_TOKENS`` or an active live session's (401 otherwise; 403 for
  the token of a session that has ended, which only reads); what that caller may do
  is then the route's to say;
- a body may be at most ``upload_limit`` bytes on ``POST /v1/extractions`` and
  ``limit`` bytes elsewhere (413 otherwise), checked on the declared length and again
  as the body arrives.

Without tokens everyone is admin, and the service listens on loopback only; a web page
the teacher visits must not reach it all the same, by DNS rebinding (a name of the
page's that resolves to 127.0.0.1) or by sending a form there. So `LoopbackGuard`
answers only a request whose ``Host`` is a loopback name or address (``localhost``,
``127.0.0.1``, ``[::1]``, any port), and whose ``Origin``, when it has one, is a
loopback origin; anything else is refused with 403 naming the header. With tokens it
is not installed: a deployment behind a proxy has names of its own, and a page cannot
send the teacher's token.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from urllib.parse import urlsplit

from starlette.concurrency import run_in_threadpool

from service.api.deps import READ_ONLY
from service.api.errors import PROBLEM
from service.settings import is_loopback
from service.store.states import SessionState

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
        The state of the live session a token is of, None when it is no session's (a
        database read, run off the event loop); asked only for a token that is not one
        of ``token_roles``.
    upload_limit, limit : int
        Bytes a body may have on an upload route, and on any other.
    """

    def __init__(self, app, token_roles: dict[str, str],
                 session_token: Callable[[str], str | None], upload_limit: int, limit: int):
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
            refused = await self._refused_caller(headers.get(b"authorization", b""))
            if refused == READ_ONLY:
                return await _answer(send, 403, "Forbidden", refused)
            if refused is not None:
                return await _answer(send, 401, "Unauthorized", refused,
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

    async def _refused_caller(self, authorization: bytes) -> str | None:
        """Why the caller is not one a body is taken from (`READ_ONLY`: a session's token
        that only reads), or None when it is."""
        scheme, _, token = authorization.decode("latin-1").partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            return "send Authorization: Bearer <token>"
        if token in self.token_roles:
            return None
        state = await run_in_threadpool(self.session_token, token)
        if state == SessionState.ACTIVE:
            return None
        return "unknown token" if state is None else READ_ONLY


class LoopbackGuard:
    """Refuse (403) a request not addressed to loopback, or sent from a page that is
    not served from loopback: for the service without tokens.

    Parameters
    ----------
    app
        The ASGI application behind it.
    """

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        hosts = [v for k, v in scope.get("headers", []) if k == b"host"]
        origins = [v for k, v in scope.get("headers", []) if k == b"origin"]
        if len(hosts) != 1 or not _loopback_authority(hosts[0].decode("latin-1")):
            shown = ", ".join(repr(h.decode("latin-1")) for h in hosts) or "none"
            return await _refused(send, "Host", f"{shown} is not a loopback name or address")
        if len(origins) > 1 or (origins and not _loopback_origin(origins[0].decode("latin-1"))):
            shown = ", ".join(repr(o.decode("latin-1")) for o in origins)
            return await _refused(send, "Origin", f"{shown} is not a page served from loopback")
        return await self.app(scope, receive, send)


def _loopback_authority(authority: str) -> bool:
    """Whether ``host[:port]`` names a loopback host (IPv6 in brackets)."""
    if authority.startswith("["):
        host, bracket, port = authority[1:].partition("]")
        if not bracket or (port and not port.startswith(":")):
            return False
        port = port[1:]
    else:
        host, _, port = authority.partition(":")
        if ":" in port:
            return False
    return bool(host) and (port == "" or port.isdigit()) and is_loopback(host)


def _loopback_origin(origin: str) -> bool:
    """Whether ``scheme://host[:port]`` is a page served from loopback."""
    parts = urlsplit(origin)
    return (parts.scheme in ("http", "https") and not parts.path and not parts.query
            and _loopback_authority(parts.netloc))


async def _refused(send, header: str, why: str) -> None:
    detail = (f"{header}: {why}; without MDSSB_TOKENS the service answers only requests "
              "to localhost, 127.0.0.1 or [::1], from pages served there")
    await _answer(send, 403, "Forbidden", detail, errors=[{"field": header, "detail": why}])


async def _too_large(send, limit: int) -> None:
    await _answer(send, 413, "Content too large", f"the body exceeds {limit} bytes")


async def _answer(send, status: int, title: str, detail: str, headers=(), errors=()) -> None:
    body = json.dumps({"type": "about:blank", "title": title, "status": status,
                       "detail": detail, "instance": None, "errors": list(errors)}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", PROBLEM.encode()),
                            (b"content-length", str(len(body)).encode()), *headers]})
    await send({"type": "http.response.body", "body": body})


class _TooLarge(Exception):
    pass
