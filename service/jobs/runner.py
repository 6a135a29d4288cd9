"""Running one claimed job, wherever it runs: a job process or a Dask task.

A run reads its job, computes it (`service.jobs.compute`) on an `Executor`, writes its
progress as it goes and, at the end, its result: the `Library` or `Sweep` row and the
job marked succeeded in one transaction that only succeeds while the job is still
running under the run's claim. A job that was cancelled or handed to another claim
meanwhile stops at its next progress report (`Superseded`) and writes nothing.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable, Iterator
from typing import Protocol

from service import clock
from service.jobs.compute import STAGES, compute, preprocessed_chunk
from service.jobs.params import JobFilter, JobParams, SweepGrid
from service.store import queries
from service.store.engine import transaction
from service.store.states import JobKind, JobState

log = logging.getLogger("mdssb.jobs")

#: Longest error message stored with a failed job.
MAX_ERROR = 10_000


class Superseded(Exception):
    """The job was cancelled or handed to another claim while it computed."""


class Executor(Protocol):
    """Where the parts of a job compute: its chunks, the shards of a sharded fit and
    the points of a sweep."""

    #: Errors that mean the executor lost part of the work (the job is retried), not
    #: that the job is wrong.
    retryable: tuple[type[BaseException], ...]

    def features(self, ids: list[str], params: JobParams) -> Iterator[tuple[list, list, list]]:
        """``(ids, groups, features)`` of the extractions ``ids``, chunk by chunk."""

    def map(self, function, *iterables):
        """``function`` over the shards of a sharded fit, results in order."""

    def sweep_map(self, function, *iterables):
        """``function`` over the points of a sweep, results in order."""


def load_chunk_features(sessions, ids: list[str], params: JobParams):
    """``(ids, groups, features)`` of the stored extractions among ``ids``, in order.

    Each chunk is read and preprocessed on its own, so a job holds the raw samples of
    one chunk at a time, and chunks can be computed anywhere that reaches the database.
    """
    with transaction(sessions, read_only=True) as session:
        recordings = queries.recordings(session, ids)
    return preprocessed_chunk(recordings, params)


def progress_writer(sessions, job_id: str, token: str) -> Callable[[float], None]:
    """Writes a job's progress, and raises `Superseded` when the job is no longer this
    claim's, so that a cancelled job stops computing.

    Within a stage it writes twice a second at most; the end of a stage (`STAGES`) is
    always written, or a job would show its last chunk's progress all through its fit.
    """
    last = {"at": 0.0, "fraction": 0.0}

    def progress(fraction: float) -> None:
        ends_stage = any(last["fraction"] < end <= fraction for end in STAGES)
        if time.monotonic() - last["at"] < 0.5 and fraction < 1 and not ends_stage:
            return
        last.update(at=time.monotonic(), fraction=fraction)
        with transaction(sessions) as session:
            mine = queries.write_progress(session, job_id, token, round(fraction, 4),
                                          clock.now())
        if not mine:
            raise Superseded(job_id)

    return progress


def check_claim(sessions, job_id: str, token: str) -> None:
    """Raise `Superseded` unless the job still runs under this claim."""
    with transaction(sessions, read_only=True) as session:
        if queries.claimed_job(session, job_id, token) is None:
            raise Superseded(job_id)


def run_job(sessions, job_id: str, token: str, executor: Executor,
            memory_mb: int = 0) -> None:
    """Compute a claimed job, then write its result atomically.

    A `MemoryError` is noted on the job and raised again: like any crash, it ends the
    attempt, and the job's dispatcher decides whether another one is due.

    Parameters
    ----------
    sessions : sessionmaker
    job_id, token : str
        The job and the claim it runs under.
    executor : Executor
        Where the chunks, shards and sweep points compute.
    memory_mb : int
        The process's address-space limit, for the message when it is hit.
    """
    try:
        job = _read_job(sessions, job_id, token)
        if job is None:
            return
        kind, params, grid, ids = job
        try:
            fields = compute(kind, params, grid, ids, executor.features(ids, params),
                             progress_writer(sessions, job_id, token), executor.map,
                             executor.sweep_map)
        except ValueError as exc:  # the job's own input: retrying cannot help
            _fail(sessions, job_id, token, str(exc))
            return
        except Superseded:
            return
        _write_result(sessions, job_id, token, fields)
    except MemoryError:
        with transaction(sessions) as session:
            queries.note_job_error(session, job_id, token,
                                   f"out of memory (limit {memory_mb or 'none'} MB)")
        raise
    except executor.retryable:
        raise  # the executor lost part of the work, not the job's fault: its dispatcher retries
    except Exception as exc:
        log.exception("job %s failed", job_id)
        _fail(sessions, job_id, token,
              f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")


def _read_job(sessions, job_id: str, token: str):
    """``(kind, params, grid, extraction ids)`` of a job still claimed, else None."""
    # A reader: on SQLite a writer's lock held while the samples are read would stall
    # every upload and progress write for as long.
    with transaction(sessions, read_only=True) as session:
        job = queries.claimed_job(session, job_id, token)
        if job is None:
            return None
        params = JobParams.model_validate(job.params)
        grid = SweepGrid.model_validate(job.grid) if job.kind == JobKind.SWEEP else None
        filter = JobFilter.model_validate(job.filter).model_dump(exclude_none=True)
        return job.kind, params, grid, queries.matching_extraction_ids(session, filter)


def _write_result(sessions, job_id: str, token: str, fields: dict) -> None:
    with transaction(sessions) as session:
        queries.lock_job(session, job_id)
        job = queries.claimed_job(session, job_id, token)
        if job is None:
            return  # cancelled or handed to another claim meanwhile: write nothing
        queries.succeed_job(session, job, fields, clock.now())


def _fail(sessions, job_id: str, token: str, error: str) -> None:
    with transaction(sessions) as session:
        queries.finish_job(session, job_id, token, JobState.FAILED, clock.now(),
                           error[:MAX_ERROR])
