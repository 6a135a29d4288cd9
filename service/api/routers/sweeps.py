"""Parameter sweeps: the scored grid of a sweep job, as a table and as a figure.

The scores come from `mdssb.sweep` (run by the job) and the figure from
`mdssb.plots.sweep_scores`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Path, Response

from service.api.deps import DbSession, Pagination, Reader
from service.api.errors import ERROR_RESPONSES, found
from service.api.figures import (
    FIGURE_RESPONSES,
    figure_format,
    figure_response,
    plotting,
    unknown_figure,
)
from service.api.schemas import Page, SweepOut, SweepSummary
from service.store import queries

router = APIRouter(prefix="/v1/sweeps", tags=["sweeps"], responses=ERROR_RESPONSES)

#: The figures a sweep has.
SWEEP_FIGURES = ("scores",)


@router.get("", response_model=Page[SweepSummary])
def list_sweeps(session: DbSession, _: Reader, paging: Pagination):
    rows, total = queries.list_sweeps(session, paging.limit, paging.offset)
    return {"items": rows, "total": total}


@router.get("/{sweep_id}", response_model=SweepOut)
def get_sweep(sweep_id: str, session: DbSession, _: Reader):
    """Every grid point with its scores, in grid order (l_seg, then m_sim, then q, then
    representation)."""
    row = found(queries.get_sweep(session, sweep_id), "sweep", sweep_id)
    return {"id": row.id, "job_id": row.job_id, "params": row.params, "grid": row.grid,
            "created_at": row.created_at, "n_extractions": len(row.extraction_ids),
            "rows": row.rows}


@router.get("/{sweep_id}/figures/{name}", response_class=Response,
            responses={200: FIGURE_RESPONSES[200], 501: FIGURE_RESPONSES[501]})
def get_sweep_figure(sweep_id: str,
                     name: Annotated[str, Path(max_length=64,
                                               pattern=r"^[a-z]+(\.(png|svg))?$")],
                     session: DbSession, _: Reader,
                     format: Literal["png", "svg"] | None = None):
    """``scores``: one heatmap per score over l_seg x m_sim, a row of them per q (per
    representation and q when the grid has several representations, each row labelled
    with its representation) (``.png``/``.svg`` suffix or ``?format=``, default PNG)."""
    stem, fmt = figure_format(name, format)
    if stem not in SWEEP_FIGURES:
        raise unknown_figure(f"no figure {stem!r}; valid names: {', '.join(SWEEP_FIGURES)}")
    plots = plotting()
    row = found(queries.get_sweep(session, sweep_id), "sweep", sweep_id)
    return figure_response(plots.sweep_scores(row.rows, title=f"sweep {row.id[:8]}"), fmt,
                           plots)
