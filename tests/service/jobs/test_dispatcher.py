"""What every dispatcher does, whatever runs its jobs: claims, give-backs, retries,
cancels and recovery, driven step by step with runs that are plain objects."""

from __future__ import annotations

import ast
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from support import add_job_row, job_row

from service.jobs.dispatcher import Dispatcher
from service.store.engine import transaction
from service.store.models import Job
from service.store.states import JobState

JOBS = Path(__file__).resolve().parents[3] / "service" / "jobs"


class Run:
    """A run that lives until a test ends it, ``lost`` saying why (None: it settled)."""

    def __init__(self):
        self.alive, self.lost, self.halted = True, None, False


class Runs(Dispatcher):
    executor = "test"

    def __init__(self, url: str, max_attempts: int = 3):
        super().__init__(url, slots=1, max_attempts=max_attempts)
        self.cannot_start: Exception | None = None

    def _start(self, job_id: str, token: str) -> Run:
        if self.cannot_start is not None:
            raise self.cannot_start
        return Run()

    def _alive(self, run: Run) -> bool:
        return run.alive

    def _lost(self, run: Run) -> str | None:
        return run.lost

    def _halt(self, run: Run) -> None:
        run.alive, run.halted = False, True


@pytest.fixture
def runs(database_url, client):
    # `client` has migrated the database; its app runs no dispatcher (workers=0).
    dispatcher = Runs(database_url, max_attempts=2)
    yield dispatcher
    dispatcher.stop()


def add(client, **fields) -> str:
    return add_job_row(client, {}, {"operator": "nobody"}, **fields)


def test_a_run_that_cannot_start_leaves_its_job_queued_without_an_attempt(client, runs):
    job_id = add(client)
    runs.cannot_start = OSError("no process left")
    assert not runs.claim()
    job = job_row(client, job_id)
    assert (job.status, job.attempts, job.claim) == (JobState.QUEUED, 0, None)
    runs.cannot_start = None
    assert runs.claim() and not runs.claim()  # the queue is empty now
    job = job_row(client, job_id)
    assert (job.status, job.attempts, job.executor) == (JobState.RUNNING, 1, "test")
    assert job.claim == runs.running[job_id][1] and job.claim.startswith(f"{runs.name}:")
    with transaction(client.app.state.sessions) as session:
        session.get(Job, job_id).cancel_requested = True
    run, _ = runs.running[job_id]
    runs.cancel()
    assert run.halted and job_id not in runs.running
    assert job_row(client, job_id).status == JobState.CANCELLED


def test_a_lost_run_is_retried_and_then_fails_with_the_reason(client, runs):
    job_id = add(client)
    for attempt in (1, 2):
        assert runs.claim()
        run, _ = runs.running[job_id]
        run.alive, run.lost = False, f"lost run {attempt}"
        runs.reap()
        job = job_row(client, job_id)
        assert job.attempts == attempt
    assert job.status == JobState.FAILED and job.claim is not None  # whose run it was
    assert job.error == "lost run 2; gave up after 2 attempts"
    assert job_id not in runs.running


def test_a_requeued_job_keeps_the_reason_its_lost_run_gave(client, runs):
    job_id = add(client)
    assert runs.claim()
    run, _ = runs.running[job_id]
    run.alive, run.lost = False, "lost"
    runs.reap()
    job = job_row(client, job_id)
    assert (job.status, job.error, job.attempts) == (JobState.QUEUED, "lost", 1)
    assert runs.claim()
    runs.running[job_id][0].alive = False  # settled by the run itself: nothing to do
    runs.reap()
    assert job_row(client, job_id).status == JobState.RUNNING and not runs.running
    with transaction(client.app.state.sessions) as session:
        session.get(Job, job_id).status = JobState.CANCELLED


def test_stop_halts_the_runs_and_gives_their_jobs_back(database_url, client):
    dispatcher = Runs(database_url)
    job_id = add(client)
    assert dispatcher.claim()
    run, _ = dispatcher.running[job_id]
    dispatcher.stop()
    assert run.halted and dispatcher.running == {}
    job = job_row(client, job_id)
    assert (job.status, job.attempts, job.claim) == (JobState.QUEUED, 0, None)
    with transaction(client.app.state.sessions) as session:
        session.get(Job, job_id).status = JobState.CANCELLED


def test_recovery_requeues_a_job_whose_dispatcher_died(client, runs):
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    claim = f"{socket.gethostname()}:{gone.stdout.strip()}:dead0000:attempt0"
    job_id = add(client, status=JobState.RUNNING, claim=claim, attempts=1)
    runs.recover()
    job = job_row(client, job_id)
    assert (job.status, job.claim, job.attempts) == (JobState.QUEUED, None, 1)
    assert "the worker running it was lost" in job.error
    with transaction(client.app.state.sessions) as session:
        session.get(Job, job_id).status = JobState.CANCELLED


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            found |= {f"{node.module}.{alias.name}" for alias in node.names}
        elif isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
    return found


def test_the_executors_are_siblings_and_the_package_runs_no_query_of_its_own():
    process, dask = _imports(JOBS / "process.py"), _imports(JOBS / "dask_executor.py")
    assert not any(name.startswith("service.jobs.dask_executor") for name in process)
    assert not any(name.startswith("service.jobs.process") for name in dask)
    statements = {f"sqlalchemy.{name}" for name in ("select", "update", "delete", "insert",
                                                    "text", "func")}
    for path in JOBS.glob("*.py"):
        assert not _imports(path) & statements, path.name
