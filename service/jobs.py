"""The durable job pool: the jobs table is the queue, each job runs in its own process.

A dispatcher (a thread in the service, or the whole of ``mdssb worker``) claims queued
jobs, starts one spawned process per job up to ``MDSSB_WORKERS``, heartbeats them,
stops a process when its job is cancelled, and re-queues the job when its process
dies (up to ``max_attempts``). A process writes its library and marks the job done in
one transaction that only succeeds while the job is still its own, so a re-run after a
crash can neither leave half a library nor a second one.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import socket
import threading
import time
import traceback
import uuid
from datetime import UTC, datetime, timedelta

from sqlalchemy import select, text, update

from . import queries
from .db import make_engine, make_sessionmaker, transaction
from .library import JobFilter, JobParams, build_library
from .models import Job, Library

log = logging.getLogger("mdssb.jobs")

#: A running job whose heartbeat is older than this is presumed lost and re-queued.
LEASE = timedelta(seconds=30)
_POLL_S = 0.2
_HEARTBEAT_S = 2.0
_HOST = socket.gethostname()


def _now() -> datetime:
    return datetime.now(UTC)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner_gone(worker: str | None) -> bool:
    """Whether the dispatcher that claimed a job is known to be dead (same host only)."""
    if not worker:
        return True
    host, _, rest = worker.partition(":")
    pid = rest.partition(":")[0]
    return host == _HOST and pid.isdigit() and not _pid_alive(int(pid))


class Dispatcher:
    """Claims and runs jobs; one per service process or ``mdssb worker``."""

    def __init__(self, url: str, slots: int, max_attempts: int = 3,
                 worker_memory_mb: int = 0):
        self.url, self.slots, self.max_attempts = url, slots, max_attempts
        self.worker_memory_mb = worker_memory_mb
        self.engine = make_engine(url)
        self.sessions = make_sessionmaker(self.engine)
        self.name = f"{_HOST}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self.running: dict[str, tuple[multiprocessing.Process, str]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._context = multiprocessing.get_context("spawn")
        self._last_heartbeat = 0.0

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> None:
        self.recover(startup=True)
        self._thread = threading.Thread(target=self.loop, name="mdssb-dispatcher", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop claiming, stop the running processes and put their jobs back in the queue."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        for job_id, (process, token) in list(self.running.items()):
            process.terminate()
            process.join(timeout=5)
            with transaction(self.sessions) as session:
                # A shutdown is not the job's fault: the attempt is given back.
                session.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                                  Job.status == "running")
                                .values(status="queued", worker=None,
                                        attempts=Job.attempts - 1))
        self.running.clear()
        self.engine.dispose()

    def loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # the loop must outlive a database hiccup
                log.exception("dispatcher tick failed")
            self._stop.wait(_POLL_S)

    def tick(self) -> None:
        self.reap()
        self.cancel()
        if time.monotonic() - self._last_heartbeat > _HEARTBEAT_S:
            self.heartbeat()
            self.recover()
        while len(self.running) < self.slots and not self._stop.is_set():
            if not self.claim():
                break

    # -- steps --------------------------------------------------------------------------

    def claim(self) -> bool:
        token = f"{self.name}:{uuid.uuid4().hex[:8]}"
        with transaction(self.sessions) as session:
            query = select(Job.id).where(Job.status == "queued").order_by(Job.created_at,
                                                                          Job.id).limit(1)
            if session.bind.dialect.name == "postgresql":
                query = query.with_for_update(skip_locked=True)
            job_id = session.scalar(query)
            if job_id is None:
                return False
            now = _now()
            session.execute(update(Job).where(Job.id == job_id, Job.status == "queued").values(
                status="running", worker=token, executor="process",
                attempts=Job.attempts + 1, started_at=now, heartbeat_at=now, error=None))
        process = self._context.Process(
            target=run_job, args=(self.url, job_id, token, os.getpid(), self.worker_memory_mb),
            name=f"mdssb-job-{job_id[:8]}", daemon=False)
        process.start()
        self.running[job_id] = (process, token)
        log.info("job %s claimed by %s (pid %s)", job_id, token, process.pid)
        return True

    def reap(self) -> None:
        for job_id, (process, token) in list(self.running.items()):
            if process.is_alive():
                continue
            process.join()
            del self.running[job_id]
            if process.exitcode == 0:
                continue
            reason = (f"worker process died (exit code {process.exitcode}"
                      f"{', killed, e.g. out of memory' if process.exitcode < 0 else ''})")
            self._retry_or_fail(job_id, token, reason)

    def _retry_or_fail(self, job_id: str, token: str | None, reason: str) -> None:
        with transaction(self.sessions) as session:
            job = session.get(Job, job_id)
            if job is None or job.status != "running" or (token and job.worker != token):
                return
            if job.error:  # the process said why before it died
                reason = f"{job.error} ({reason})"
            if job.attempts >= self.max_attempts:
                job.status, job.finished_at = "failed", _now()
                job.error = f"{reason}; gave up after {job.attempts} attempts"
            else:
                job.status, job.worker, job.error = "queued", None, reason
            log.warning("job %s: %s -> %s", job_id, reason, job.status)

    def cancel(self) -> None:
        if not self.running:
            return
        with transaction(self.sessions) as session:
            wanted = set(session.scalars(select(Job.id).where(
                Job.id.in_(list(self.running)), Job.cancel_requested.is_(True))))
        for job_id in wanted:
            process, token = self.running.pop(job_id)
            process.terminate()
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
                process.join()
            with transaction(self.sessions) as session:
                session.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                                  Job.status == "running")
                                .values(status="cancelled", finished_at=_now()))

    def heartbeat(self) -> None:
        self._last_heartbeat = time.monotonic()
        if not self.running:
            return
        with transaction(self.sessions) as session:
            session.execute(update(Job).where(
                Job.worker.in_([token for _, token in self.running.values()]),
                Job.status == "running").values(heartbeat_at=_now()))

    def recover(self, startup: bool = False) -> None:
        """Re-queue running jobs whose dispatcher died or whose lease ran out."""
        mine = {token for _, token in self.running.values()}
        with transaction(self.sessions) as session:
            rows = session.execute(select(Job.id, Job.worker, Job.heartbeat_at).where(
                Job.status == "running")).all()
        stale = _now() - LEASE
        for job_id, worker, beat in rows:
            if worker in mine:
                continue
            if _owner_gone(worker) or beat is None or beat < stale:
                self._retry_or_fail(job_id, worker, "the worker running it was lost "
                                    "(service or worker killed)")


# -- the job process ----------------------------------------------------------------------


def run_job(url: str, job_id: str, token: str, parent_pid: int, memory_mb: int = 0) -> None:
    """Entry point of a spawned job process: compute, then write the library atomically."""
    if memory_mb:
        import resource

        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    _watch_parent(parent_pid)
    engine = make_engine(url)
    sessions = make_sessionmaker(engine)
    try:
        with transaction(sessions) as session:
            job = session.get(Job, job_id)
            if job is None or job.worker != token or job.status != "running":
                return
            params = JobParams.model_validate(job.params)
            filter = JobFilter.model_validate(job.filter).model_dump(exclude_none=True)
            recordings = queries.recordings(session, queries.matching_extraction_ids(
                session, filter))
        last = [0.0]

        def progress(fraction: float) -> None:
            if time.monotonic() - last[0] < 0.5 and fraction < 1:
                return
            last[0] = time.monotonic()
            with transaction(sessions) as s:
                s.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                            Job.status == "running")
                          .values(progress=round(fraction, 4), heartbeat_at=_now()))

        try:
            fields = build_library(recordings, params, progress)
        except ValueError as exc:  # the job's own input: retrying cannot help
            _finish(sessions, job_id, token, status="failed", error=str(exc))
            return
        with transaction(sessions) as session:
            if session.bind.dialect.name == "postgresql":
                session.execute(text("SELECT 1 FROM jobs WHERE id = :id FOR UPDATE"),
                                {"id": job_id})
            job = session.get(Job, job_id)
            if job is None or job.worker != token or job.status != "running":
                return  # cancelled or handed to another worker meanwhile: write nothing
            library = Library(job_id=job_id, **fields)
            session.add(library)
            session.flush()
            job.status, job.progress, job.library_id = "succeeded", 1.0, library.id
            job.finished_at = _now()
    except MemoryError:
        # Like any crash: record why, then exit non-zero so the dispatcher decides
        # whether another attempt is due.
        with transaction(sessions) as session:
            session.execute(update(Job).where(Job.id == job_id, Job.worker == token)
                            .values(error=f"out of memory (limit {memory_mb or 'none'} MB)"))
        os._exit(75)
    except Exception as exc:
        log.exception("job %s failed", job_id)
        _finish(sessions, job_id, token, status="failed",
                error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")
    finally:
        engine.dispose()


def _finish(sessions, job_id: str, token: str, status: str, error: str) -> None:
    with transaction(sessions) as session:
        session.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                          Job.status == "running")
                        .values(status=status, error=error[:10_000], finished_at=_now()))


def _watch_parent(parent_pid: int) -> None:
    """Exit when the dispatcher that started this process is gone (killed with -9)."""

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(70)
            time.sleep(1.0)

    threading.Thread(target=watch, name="mdssb-parent-watch", daemon=True).start()
