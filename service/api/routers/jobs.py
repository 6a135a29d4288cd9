"""MDSSB jobs (a library or a parameter sweep): submit (202), list, progress, cancel."""

from __future__ import annotations

import json
from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, BackgroundTasks, Header, Request
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    model_validator,
)

from service.api import idempotency
from service.api.deps import STUDENT, DbSession, Pagination, Reader, Writer
from service.api.errors import ERROR_RESPONSES, Problem, found, not_found
from service.api.schemas import JobKindName, JobStatus
from service.jobs.params import GRID_AXES, JobFilter, JobParams, SweepGrid, stored_grid
from service.store import queries
from service.store.states import JobKind, JobState

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=ERROR_RESPONSES)

_ROUTE = "POST /v1/jobs"


class LibraryJobIn(BaseModel):
    """One MDSSB fit over the filtered extractions; its result is a library."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal[JobKind.LIBRARY.value] = JobKind.LIBRARY.value
    params: JobParams = Field(default_factory=JobParams)
    filter: JobFilter = Field(default_factory=JobFilter)


class SweepJobIn(BaseModel):
    """MDSSB at every point of a grid, each fit scored; its result is a sweep."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal[JobKind.SWEEP.value]
    params: JobParams = Field(default_factory=JobParams,
                              description="what holds at every point of the grid")
    filter: JobFilter = Field(default_factory=JobFilter)
    grid: SweepGrid = Field(description="the values of l_seg, m_sim, q and representation "
                                        "to try; an axis left out tries the value of params")

    @model_validator(mode="after")
    def _axes_from_params(self):
        # An axis the grid leaves out holds what params says, so a sweep asked for
        # {"l_seg": [50, 100]} with params {"representation": "spectrum"} sweeps spectra.
        for axis in GRID_AXES:
            if axis not in self.grid.model_fields_set:
                setattr(self.grid, axis, [getattr(self.params, axis)])
        return self


def _kind(body) -> str | None:
    """Which job a body is (no kind: a library); None refuses it, naming ``kind``."""
    if isinstance(body, BaseModel):
        kind = body.kind
    elif isinstance(body, dict):
        kind = body.get("kind", JobKind.LIBRARY)
    else:
        kind = JobKind.LIBRARY  # not an object at all: the library shape says so
    return f"kind={kind}" if kind in tuple(JobKind) else None


JobIn = Annotated[Annotated[LibraryJobIn, Tag("kind=library")]
                  | Annotated[SweepJobIn, Tag("kind=sweep")],
                  Discriminator(_kind, custom_error_type="job_kind",
                                custom_error_message="must be library or sweep",
                                custom_error_context={"field": "kind"})]


class JobOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    kind: JobKindName
    status: JobStatus
    progress: float
    params: dict
    filter: dict
    grid: Annotated[dict | None, BeforeValidator(stored_grid)]
    library_id: str | None
    sweep_id: str | None
    error: str | None
    executor: str | None = Field(description="process (the local pool) or dask")
    worker: str | None = Field(validation_alias="claim",
                               description="the claim: dispatcher and attempt")
    node: str | None = Field(description="the Dask worker computing it (dask only)")
    attempts: int
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class JobPage(BaseModel):
    items: list[JobOut]
    total: int


@router.post("", status_code=202, response_model=JobOut)
def submit_job(job: JobIn, session: DbSession, _: Writer, request: Request,
               background: BackgroundTasks,
               idempotency_key: Annotated[str | None, Header(max_length=200)] = None):
    dispatcher = getattr(request.app.state, "dispatcher", None)
    if dispatcher is not None:
        # Background tasks run after the response, so after the job row is committed:
        # this service's dispatcher starts it now instead of at its next poll.
        background.add_task(dispatcher.wake)
    params = job.params.model_dump()
    filter = job.filter.model_dump(exclude_none=True)
    grid = job.grid.model_dump() if job.kind == JobKind.SWEEP else None
    print_ = idempotency.fingerprint(
        json.dumps([params, filter] + ([job.kind, grid] if grid else []),
                   sort_keys=True).encode())
    answer = idempotency.replay(session, idempotency_key, _ROUTE, print_)
    if answer is not None:
        return answer
    row = queries.add_job(session, params, filter, job.kind, grid)
    out = JobOut.model_validate(row).model_dump(mode="json")
    return idempotency.respond(session, idempotency_key, _ROUTE, print_, 202, out)


@router.get("", response_model=JobPage)
def list_jobs(session: DbSession, caller: Reader, paging: Pagination,
              status: JobStatus | None = None):
    """Every job; a student, who cannot submit one, has none."""
    if caller.role == STUDENT:
        return {"items": [], "total": 0}
    rows, total = queries.list_jobs(session, status, paging.limit, paging.offset)
    return {"items": rows, "total": total}


@router.get("/{job_id}", response_model=JobOut)
def get_job(job_id: str, session: DbSession, caller: Reader):
    """A job; for a student none exists (404), as it has none of its own."""
    if caller.role == STUDENT:
        raise not_found("job", job_id)
    return found(queries.get_job(session, job_id), "job", job_id)


@router.post("/{job_id}/cancel", response_model=JobOut)
def cancel_job(job_id: str, session: DbSession, _: Writer):
    row = found(queries.get_job(session, job_id), "job", job_id)
    if JobState(row.status).final:
        raise Problem(409, "Conflict", f"the job has already {row.status}",
                      [{"field": "job_id", "detail": f"status is {row.status}"}])
    if row.status == JobState.QUEUED:
        row.status = JobState.CANCELLED
    row.cancel_requested = True  # a running job is stopped by its dispatcher
    session.flush()
    return row
