"""The teachers' web view and the API's reference pages, all served from the package.

`/` is the page (plain ES modules and CSS under ``static/``, no build step), `/static/`
its files, `/docs` the Swagger UI and `/redoc` ReDoc over the service's OpenAPI
document. Their scripts and styles are vendored under ``static/vendor/<package>/``
with their licences, so a service with no way out to the internet serves them all the
same. None of these routes asks for a token: the page holds no data, and every call it
makes to ``/v1`` is the API's to allow or refuse.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parent / "static"
VENDOR = "/static/vendor"
SWAGGER = f"{VENDOR}/swagger-ui-dist"
REDOC = f"{VENDOR}/redoc/bundles/redoc.standalone.js"
FAVICON = f"{SWAGGER}/favicon-32x32.png"
#: Revalidated on every load (a cheap 304 while unchanged): an upgraded service is
#: never shown with the modules of the one before.
NO_CACHE = {"Cache-Control": "no-cache"}

router = APIRouter(include_in_schema=False)


class _Static(StaticFiles):
    """`StaticFiles` whose answers are revalidated on each load (`NO_CACHE`)."""

    def file_response(self, *args, **kwargs):
        response = super().file_response(*args, **kwargs)
        response.headers.update(NO_CACHE)
        return response


@router.get("/", response_class=FileResponse)
def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html", headers=NO_CACHE)


@router.get("/docs", response_class=HTMLResponse)
def swagger_ui(request: Request) -> HTMLResponse:
    app = request.app
    return get_swagger_ui_html(
        openapi_url=app.openapi_url, title=f"{app.title}: Swagger UI",
        swagger_js_url=f"{SWAGGER}/swagger-ui-bundle.js",
        swagger_css_url=f"{SWAGGER}/swagger-ui.css", swagger_favicon_url=FAVICON,
        # The default would send the document to validator.swagger.io for a badge.
        swagger_ui_parameters={"validatorUrl": None})


@router.get("/redoc", response_class=HTMLResponse)
def redoc(request: Request) -> HTMLResponse:
    app = request.app
    return get_redoc_html(openapi_url=app.openapi_url, title=f"{app.title}: ReDoc",
                          redoc_js_url=REDOC, redoc_favicon_url=FAVICON,
                          with_google_fonts=False)


def install(app: FastAPI) -> None:
    """Serve the page, its files and the reference pages from ``app``.

    ``app`` must be made with ``docs_url=None, redoc_url=None``: FastAPI's own pages
    would load their scripts from a CDN.
    """
    app.include_router(router)
    app.mount("/static", _Static(directory=STATIC), name="static")
