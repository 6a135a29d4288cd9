"""MDSSB jobs: submit (202), list, progress, cancel."""

from __future__ import annotations

import json
from datetime import datetime
from typing import Annotated, Literal

from fastapi import APIRouter, BackgroundTasks, Header, Query, Request
from pydantic import BaseModel, ConfigDict, Field

from .. import idempotency, queries
from ..deps import DbSession, Reader, Writer
from ..errors import ERROR_RESPONSES, Problem, found
from ..library import JobFilter, JobParams

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=ERROR_RESPONSES)

_ROUTE = "POST /v1/jobs"


class JobIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    params: JobParams = Field(default_factory=JobParams)
    filter: JobFilter = Field(default_factory=JobFilter)


class JobOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    status: Literal["queued", "running", "succeeded", "failed", "cancelled"]
    progress: float
    params: dict
    filter: dict
    library_id: str | None
    error: str | None
    executor: str | None
    worker: str | None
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
    print_ = idempotency.fingerprint(json.dumps([params, filter], sort_keys=True).encode())
    answer = idempotency.replay(session, idempotency_key, _ROUTE, print_)
    if answer is not None:
        return answer
    row = queries.add_job(session, params, filter)
    out = JobOut.model_validate(row).model_dump(mode="json")
    return idempotency.respond(session, idempotency_key, _ROUTE, print_, 202, out)


@router.get("", response_model=JobPage)
def list_jobs(session: DbSession, _: Reader,
              status: Literal["queued", "running", "succeeded", "failed", "cancelled"]
              | None = None,
              limit: Annotated[int, Query(ge=1, le=1000)] = 100,
              offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0):
    rows, total = queries.list_jobs(session, status, limit, offset)
    return {"items": rows, "total": total}


@router.get("/{job_id}", response_model=JobOut)
def get_job(job_id: str, session: DbSession, _: Reader):
    return found(queries.get_job(session, job_id), "job", job_id)


@router.post("/{job_id}/cancel", response_model=JobOut)
def cancel_job(job_id: str, session: DbSession, _: Writer):
    row = found(queries.get_job(session, job_id), "job", job_id)
    if row.status in ("succeeded", "failed", "cancelled"):
        raise Problem(409, "Conflict", f"the job has already {row.status}",
                      [{"field": "job_id", "detail": f"status is {row.status}"}])
    if row.status == "queued":
        row.status = "cancelled"
    row.cancel_requested = True  # a running job is stopped by its dispatcher
    session.flush()
    return row
