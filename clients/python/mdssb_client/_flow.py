"""The steps a call is made of, and the retry loop, without any I/O.

Every call of the client is a generator (a *flow*) that yields steps and receives their
results; `Client` and `AsyncClient` differ only in how they carry the steps out:

- `Send` an HTTP request: the result is the ``httpx.Response``, or the
  ``httpx.TransportError`` it raised (as a value, not raised into the flow);
- `Sleep` for a while: the result is None;
- `Item`: hand one value of an iterator (a paginated list) to the caller.

So the retry rules, the request building and the parsing of answers exist once.
"""

from __future__ import annotations

import email.utils
import json
import math
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

import httpx

from .errors import ConnectionFailed, MDSSBError, error_class

PROBLEM = "application/problem+json"


@dataclass(frozen=True)
class Request:
    """One HTTP request, sent unchanged on every retry (so its Idempotency-Key too)."""

    method: str
    path: str
    params: dict[str, Any] | None = None
    content: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    #: Sending it again cannot repeat an effect: a read, or a POST with an
    #: Idempotency-Key. Others are resent only when they surely never arrived.
    replayable: bool = True
    #: Statuses that are answers to parse rather than errors (e.g. 503 of /readyz).
    accept: tuple[int, ...] = ()


@dataclass(frozen=True)
class Send:
    request: Request


@dataclass(frozen=True)
class Sleep:
    seconds: float


@dataclass(frozen=True)
class Item:
    value: Any


Flow = Generator[Send | Sleep | Item, Any, Any]

# Raised before any byte of the request left: resending cannot repeat an effect.
_NOT_SENT = (httpx.ConnectError, httpx.ConnectTimeout, httpx.PoolTimeout)


def json_request(method: str, path: str, body: Any, **kw) -> Request:
    """A request with a JSON body, serialised once so that retries send the same bytes."""
    content = json.dumps(body, allow_nan=False, separators=(",", ":")).encode()
    headers = {"content-type": "application/json", **kw.pop("headers", {})}
    return Request(method, path, content=content, headers=headers, **kw)


@dataclass(frozen=True)
class RetryPolicy:
    """When and how long to wait before sending a request again.

    Parameters
    ----------
    retries : int
        Resends after the first attempt (0: none).
    backoff : float
        Seconds before the first resend; doubled for each further one.
    max_delay : float
        Longest wait between two attempts, also for a server's ``Retry-After``.
    """

    retries: int = 3
    backoff: float = 0.5
    max_delay: float = 60.0

    def delay(self, request: Request, outcome, attempt: int) -> float | None:
        """Seconds to wait before attempt ``attempt + 1``, or None to stop here."""
        if attempt >= self.retries:
            return None
        wait = min(self.backoff * 2 ** attempt, self.max_delay)
        if isinstance(outcome, BaseException):
            if request.replayable or isinstance(outcome, _NOT_SENT):
                return wait
            return None
        status = outcome.status_code
        if status in request.accept:
            return None
        # 429 and 503 say the request was not handled; other 5xx may have had an effect.
        if status in (429, 503) or (status >= 500 and request.replayable):
            after = retry_after(outcome)
            return min(after, self.max_delay) if after is not None else wait
        return None


def retry_after(response: httpx.Response) -> float | None:
    """The ``Retry-After`` header in seconds (delta-seconds or an HTTP date)."""
    value = response.headers.get("retry-after")
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        seconds = when.timestamp() - time.time()
    return max(0.0, seconds) if math.isfinite(seconds) else None


def exchange(request: Request, policy: RetryPolicy,
             parse: Callable[[httpx.Response], Any]) -> Flow:
    """Send ``request`` (with retries) and parse its answer, or raise the matching error."""
    attempt = 0
    while True:
        outcome = yield Send(request)
        wait = policy.delay(request, outcome, attempt)
        if wait is None:
            break
        yield Sleep(wait)
        attempt += 1
    attempts = attempt + 1
    if isinstance(outcome, BaseException):
        raise ConnectionFailed(
            f"{request.method} {request.path}: {type(outcome).__name__}: {outcome} "
            f"(after {attempts} attempt{'s' * (attempts > 1)})",
            method=request.method, url=request.path, attempts=attempts) from outcome
    if not 200 <= outcome.status_code < 300 and outcome.status_code not in request.accept:
        raise error_for(request, outcome, attempts)
    try:
        return parse(outcome)
    except ValueError as exc:  # not JSON, or not the shape the model expects
        raise MDSSBError(f"{request.method} {request.path}: unexpected answer: {exc}",
                         status=outcome.status_code, method=request.method,
                         url=str(outcome.request.url), attempts=attempts) from exc


def error_for(request: Request, response: httpx.Response, attempts: int = 1) -> MDSSBError:
    """The exception for an error answer, carrying its problem details."""
    problem: dict = {}
    try:
        body = response.json()
        if isinstance(body, dict):
            problem = body
    except ValueError:
        pass
    if not problem:
        problem = {"title": response.reason_phrase, "status": response.status_code,
                   "detail": response.text[:500] or None}
    status = response.status_code
    detail = problem.get("detail") or problem.get("title") or response.reason_phrase
    message = f"{status} {problem.get('title') or response.reason_phrase}: {detail} " \
              f"({request.method} {request.path})"
    return error_class(status)(message, status=status, problem=problem,
                               method=request.method, url=str(response.request.url),
                               attempts=attempts)
