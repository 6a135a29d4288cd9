"""How figures are served: their names' format suffix, the media types, the 501 when
matplotlib is missing, the 404 for an unknown name. The figures themselves come from
`mdssb.plots`."""

from __future__ import annotations

from fastapi import Response

from service.api.errors import ERROR_RESPONSES, Problem, field_problem

FIGURE_FORMATS = {"png": "image/png", "svg": "image/svg+xml"}


def unknown_figure(detail: str) -> Problem:
    return Problem(404, "Not found", detail, [{"field": "name", "detail": detail}])


def figure_format(name: str, format: str | None) -> tuple[str, str]:
    """A figure name's stem and format: its ``.png``/``.svg`` suffix, else ``format``,
    else PNG (a suffix decides when both are given)."""
    stem, dot, suffix = name.rpartition(".")
    if not dot:
        return name, format or "png"
    if suffix.lower() not in FIGURE_FORMATS:
        raise field_problem("name", f"unknown format suffix {suffix!r}; use .png or .svg")
    return stem, suffix.lower()


def plotting():
    """`mdssb.plots`, or 501 when matplotlib (the plots extra) is not installed."""
    try:
        from mdssb import plots
    except ImportError as exc:
        raise Problem(501, "Not implemented", str(exc)) from None
    return plots


def figure_response(fig, fmt: str, plots) -> Response:
    """A rendered figure; immutable results, so clients may keep it an hour."""
    return Response(plots.render(fig, fmt), media_type=FIGURE_FORMATS[fmt],
                    headers={"Cache-Control": "private, max-age=3600"})


FIGURE_RESPONSES = {
    200: {
        "description": "The figure as PNG (150 dpi) or SVG.",
        "content": {"image/png": {"schema": {"type": "string", "format": "binary"}},
                    "image/svg+xml": {"schema": {"type": "string"}}},
    },
    409: {**ERROR_RESPONSES[409],
          "description": "The extraction a segmentation draws was deleted since the library "
                         "was built"},
    501: {**ERROR_RESPONSES[500],
          "description": "matplotlib (the mdssb[plots] extra) is not installed"},
}
