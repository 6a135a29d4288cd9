"""One exception per failure class, all subclasses of `MDSSBError`.

The service answers every error as RFC 9457 problem details
(``application/problem+json``): ``type``, ``title``, ``status``, ``detail``,
``instance`` and ``errors``, a list of ``{"field", "detail"}`` naming what was wrong.
Each exception keeps that body as ``.problem``.
"""

from __future__ import annotations

from typing import Any


class MDSSBError(Exception):
    """Base class of every error the client raises.

    Attributes
    ----------
    status : int or None
        The HTTP status of the answer; None when there was no answer.
    problem : dict
        The server's problem+json body (empty when there was none).
    errors : list of dict
        ``{"field": ..., "detail": ...}`` entries of the problem, naming offending fields.
    method, url : str or None
        The request that failed.
    attempts : int
        How many times the request was sent (retries included).
    """

    def __init__(self, message: str, *, status: int | None = None,
                 problem: dict | None = None, method: str | None = None,
                 url: str | None = None, attempts: int = 1):
        super().__init__(message)
        self.status = status
        self.problem: dict[str, Any] = dict(problem or {})
        self.method, self.url, self.attempts = method, url, attempts

    @property
    def title(self) -> str | None:
        return self.problem.get("title")

    @property
    def detail(self) -> str | None:
        return self.problem.get("detail")

    @property
    def errors(self) -> list[dict[str, str]]:
        errors = self.problem.get("errors")
        return [e for e in errors if isinstance(e, dict)] if isinstance(errors, list) else []

    @property
    def fields(self) -> list[str]:
        """The offending fields the server named, in its order."""
        return [str(e.get("field")) for e in self.errors]


class NotFound(MDSSBError):
    """404: no such tooth, extraction, job, library, session or figure."""


class ValidationFailed(MDSSBError):
    """400 or 422: the request was refused; ``.errors`` names each offending field."""


class AuthError(MDSSBError):
    """401 (no or unknown token) or 403 (the token's role may not do this)."""


class Conflict(MDSSBError):
    """409: the request contradicts the current state (e.g. ending an ended session, or an
    Idempotency-Key reused with a different body)."""


class RateLimited(MDSSBError):
    """429, still refused after the configured retries."""


class ServerError(MDSSBError):
    """5xx, still failing after the configured retries."""


class ConnectionFailed(MDSSBError):
    """The service could not be reached (refused, reset, timed out) after the retries.

    ``.__cause__`` is the underlying ``httpx`` exception.
    """


class JobFailed(MDSSBError):
    """A job ended ``failed`` or ``cancelled`` while waiting for it.

    Attributes
    ----------
    job : Job
        The job as last read; ``job.error`` holds the server's error text.
    """

    def __init__(self, job):
        error = job.error or ("cancelled" if job.status == "cancelled" else "no error text")
        super().__init__(f"job {job.id} {job.status}: {error}",
                         problem={"title": f"Job {job.status}", "detail": job.error})
        self.job = job


class WaitTimeout(MDSSBError, TimeoutError):
    """Waiting for something (a job, a live session's endpoint) took longer than allowed."""


_BY_STATUS: dict[int, type[MDSSBError]] = {
    400: ValidationFailed, 401: AuthError, 403: AuthError, 404: NotFound, 409: Conflict,
    422: ValidationFailed, 429: RateLimited,
}


def error_class(status: int) -> type[MDSSBError]:
    """The exception class for an HTTP error status."""
    if status in _BY_STATUS:
        return _BY_STATUS[status]
    return ServerError if status >= 500 else MDSSBError
