"""Errors as RFC 9457 problem details (``application/problem+json``) naming the field."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("mdssb.service")

PROBLEM = "application/problem+json"


class FieldError(BaseModel):
    field: str
    detail: str


class ProblemDetails(BaseModel):
    """The body of every error response."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[FieldError] = []


class Problem(Exception):
    """Raise to answer with a problem+json response."""

    def __init__(self, status: int, title: str, detail: str | None = None,
                 errors: list[dict] | None = None, headers: dict | None = None):
        super().__init__(detail or title)
        self.status, self.title, self.detail = status, title, detail
        self.errors = errors or []
        self.headers = headers


def not_found(kind: str, ident) -> Problem:
    detail = f"no {kind} with id {ident!r}"
    return Problem(404, "Not found", detail, [{"field": f"{kind}_id", "detail": detail}])


def found(row, kind: str, ident):
    """``row``, or a 404 naming ``<kind>_id`` when it is None."""
    if row is None:
        raise not_found(kind, ident)
    return row


def field_problem(field: str, detail: str, status: int = 422) -> Problem:
    return Problem(status, "Invalid request", f"{field}: {detail}",
                   [{"field": field, "detail": detail}])


def problem_response(request: Request, status: int, title: str, detail: str | None = None,
                     errors: list[dict] | None = None, headers: dict | None = None
                     ) -> JSONResponse:
    body = ProblemDetails(title=title, status=status, detail=detail,
                          instance=str(request.url.path), errors=errors or [])
    return JSONResponse(body.model_dump(), status_code=status, media_type=PROBLEM,
                        headers=headers)


def _location(loc) -> str:
    # ("body", "samples", "t", 3) -> "samples.t[3]"; query/path parameters keep their name.
    # A tagged union's member is named by its tag, "kind=sweep" (a name no field has):
    # it says which shape was read, not where the field is.
    parts = [p for p in loc if p not in ("body", "query", "path", "header")
             and not (isinstance(p, str) and "=" in p)]
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "body"


def _allowed(request: Request) -> list[str]:
    from starlette.routing import Match

    methods = set()
    for route in request.app.routes:
        match, _ = route.matches({**request.scope, "method": "GET"})
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= set(route.methods)
    return sorted(methods)


def install(app: FastAPI) -> None:
    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem):
        return problem_response(request, exc.status, exc.title, exc.detail, exc.errors,
                                exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        # An error raised for a whole body may name its field in its context.
        errors = [{"field": (e.get("ctx") or {}).get("field") or _location(e.get("loc", ())),
                   "detail": e.get("msg", "invalid")} for e in exc.errors()]
        detail = "; ".join(f"{e['field']}: {e['detail']}" for e in errors)
        return problem_response(request, 422, "Invalid request", detail, errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        title = {404: "Not found", 405: "Method not allowed", 401: "Unauthorized",
                 403: "Forbidden", 413: "Content too large"}.get(exc.status_code, "Error")
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405:
            # Starlette names only the first matching route's methods; a path served by
            # several routes (GET and POST /v1/extractions) allows all of theirs.
            headers = {**(headers or {}), "Allow": ", ".join(_allowed(request))}
        return problem_response(request, exc.status_code, title, str(exc.detail),
                                headers=headers)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception):
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(request, 500, "Internal error",
                                "the service failed to handle this request")


#: OpenAPI description of the error responses every route may give.
ERROR_RESPONSES = {
    status: {"model": ProblemDetails, "description": text,
             "content": {PROBLEM: {"schema": {"$ref": "#/components/schemas/ProblemDetails"}}}}
    for status, text in {400: "Bad request", 401: "Missing or unknown token",
                         403: "Not allowed for this role", 404: "Not found",
                         409: "Conflict", 413: "Body too large",
                         415: "Unsupported content type", 422: "Invalid input",
                         500: "Internal error"}.items()
}
