"""Errors as RFC 9457 problem details (``application/problem+json``) naming the field."""

from __future__ import annotations

import logging
import re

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


_SOURCES = ("body", "query", "path", "header")
_MISSING = object()
#: A union member's name in a pydantic location (``constrained-float``,
#: ``literal['auto']``, ``function-before[_integral(), constrained-int]``, ``list[int]``):
#: no field of the API is named like that.
_MEMBER = re.compile(r".*[^A-Za-z0-9_].*")


def _path(loc, body=_MISSING) -> tuple[list, list[str]]:
    """The parts of ``loc`` that name the field as the client wrote it, and the union
    members pydantic tried on the way (which the client never wrote).

    Pydantic names a union's member in the location of each member's error:
    ``("body", "params", "m_sim", "constrained-float")``, ``(..., "literal['auto']")``,
    a model member by its class name, a tagged union's by its tag (``kind=sweep``). A
    part is a field when the body holds it there; it is a member when the body holds
    something else there (a number has no fields), or when it is spelled as no field
    is (the tag, and pydantic's names of non-model members, which follow a field: the
    first part is a field, or a header named ``idempotency-key``)."""
    parts, members = [], []
    # Only the body can be walked; a query, path or header parameter is named as it is.
    value = body if loc and loc[0] == "body" else _MISSING
    rest = list(loc[1:] if loc and loc[0] in _SOURCES else loc)
    for k, p in enumerate(rest):
        if isinstance(p, int):
            parts.append(p)
            value = value[p] if isinstance(value, list) and -len(value) <= p < len(value) \
                else _MISSING
        elif isinstance(value, dict) and p in value:  # a key the client wrote
            parts.append(p)
            value = value[p]
        elif isinstance(p, str) and ("=" in p or (k and _MEMBER.fullmatch(p))):
            members.append(p)
        elif value is _MISSING or (isinstance(value, dict) and k == len(rest) - 1):
            # A field the body lacks ("Field required"), or one of a parameter or a
            # body that cannot be walked: the field's own name.
            parts.append(p)
            value = _MISSING
        else:
            members.append(p)  # a model member's class name, or a member of a scalar
    return parts, members


def _name(parts) -> str:
    # ["samples", "t", 3] -> "samples.t[3]"; query/path parameters keep their name. A
    # union's member is not in it: it says which shape was tried, not where the field is.
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "body"


_BOUNDS = {"greater_than": ("gt", "greater than {}"),
           "greater_than_equal": ("ge", "of at least {}"),
           "less_than": ("lt", "less than {}"), "less_than_equal": ("le", "of at most {}")}


def _alternative(member: str, error: dict) -> str:
    """What one union member would have taken, in words: ``a positive number``,
    ``"auto"``; from the member's name and the error's type and context."""
    kind, ctx = error.get("type", ""), error.get("ctx") or {}
    if kind == "literal_error" and "expected" in ctx:
        return re.sub(r"'([^']*)'", r'"\1"', str(ctx["expected"]))
    name = member.split("[", 1)[0] if member.startswith("literal") else member
    noun = "an integer" if re.search(r"\bint\b|-int\b", name) else \
        "a number" if "float" in name or "decimal" in name else \
        "text" if re.search(r"\bstr\b|-str\b", name) else None
    if noun and kind in _BOUNDS and _BOUNDS[kind][0] in ctx:
        bound = ctx[_BOUNDS[kind][0]]
        if kind == "greater_than" and bound == 0:
            return noun.replace("an integer", "a positive integer").replace(
                "a number", "a positive number")
        return f"{noun} {_BOUNDS[kind][1].format(bound)}"
    if noun == "a number" and kind == "finite_number":
        return "a finite number"
    if noun:
        return noun
    message = str(error.get("msg", "valid"))
    return message.removeprefix("Input should be ").removeprefix("input should be ")


def _one_of(alternatives: list[str]) -> str:
    alternatives = list(dict.fromkeys(alternatives))
    if len(alternatives) == 1:
        return f"must be {alternatives[0]}"
    return f"must be {', '.join(alternatives[:-1])} or {alternatives[-1]}"


def field_errors(errors, body=_MISSING) -> list[dict]:
    """pydantic's errors as ``{"field", "detail"}``, each field named as the client
    wrote it. The errors of a union's members (one per member tried) become one error
    of the field: ``params.m_sim: must be a positive number or "auto"``."""
    out, unions = [], {}
    for e in errors:
        loc = e.get("loc", ())
        # An error raised for a whole body may name its field in its context.
        named = (e.get("ctx") or {}).get("field") or (
            "body" if e.get("type") == "json_invalid" else None)  # loc: the character
        parts, members = _path(loc, body)
        field = named or _name(parts)
        # A member's own nested field ("ModelName", "x") is that field's error, not a
        # member's alternative; so is a tagged union's member (its tag names the shape).
        tried = [m for m in members if "=" not in m]
        if named or not tried or loc[-1] not in tried:
            out.append({"field": field, "detail": e.get("msg", "invalid")})
            continue
        if field not in unions:
            unions[field] = {"field": field, "alternatives": []}
            out.append(unions[field])
        unions[field]["alternatives"].append(_alternative(str(loc[-1]), e))
    return [{"field": e["field"], "detail": _one_of(e["alternatives"])}
            if "alternatives" in e else e for e in out]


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
        body = exc.body if isinstance(exc.body, dict | list) else _MISSING
        errors = field_errors(exc.errors(), body)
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
