"""The durable job pool: the jobs table is the queue, each job runs in its own process.

A dispatcher (a thread in the service, or the whole of ``mdssb worker``) claims queued
jobs, runs each in a spawned process of its own, up to ``MDSSB_WORKERS`` at a time,
heartbeats them, stops a process when its job is cancelled, and re-queues the job when
its process dies (up to ``max_attempts``). A process writes its library and marks the
job done in one transaction that only succeeds while the job is still its own, so a
re-run after a crash can neither leave half a library nor a second one.

Starting a process costs more than a second of imports (numpy, scipy, SQLAlchemy,
mdssb), so the dispatcher keeps a *spare* per free slot: a process spawned ahead of
time that has done its imports and waits on a pipe for the one job it will run. A
claimed job goes to a spare and the slot's next spare starts once the job is over.
A spare holds no job: it exits at end of file on its pipe (the dispatcher stopped or
died) and costs no attempt when it is lost.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import multiprocessing.util
import os
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from datetime import timedelta
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

from sqlalchemy import Engine, select, text, update
from sqlalchemy.orm import configure_mappers

from service import clock
from service.jobs.compute import (
    CHUNK,
    STAGES,
    JobFilter,
    JobParams,
    SweepGrid,
    compute,
    preprocessed_chunk,
)
from service.store import queries
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.models import Job, Library, Sweep

log = logging.getLogger("mdssb.jobs")

#: A running job whose heartbeat is older than this is presumed lost and re-queued.
LEASE = timedelta(seconds=30)
_POLL_S = 0.2
_HEARTBEAT_S = 2.0
#: After a spare died without a job, wait this long before starting spares again, so a
#: broken installation does not spawn processes in a loop (jobs still get cold ones).
_SPARE_BACKOFF_S = 10.0
_HOST = socket.gethostname()
#: glibc's ``mallopt`` parameters (malloc.h) and its largest mmap threshold (64-bit).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024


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


def _end(process: BaseProcess) -> None:
    """Stop a child process and wait for it: SIGTERM, then SIGKILL if it lingers."""
    process.terminate()
    process.join(timeout=5)
    if process.is_alive():
        process.kill()
        process.join()


@dataclass
class _Spare:
    """A job process that is starting or waiting for its job, and the pipe to send it."""

    process: BaseProcess
    assignments: Connection


def _close_pipes(spares: list[_Spare]) -> None:
    for spare in spares:
        spare.assignments.close()


class Dispatcher:
    """Claims and runs jobs; one per service process or ``mdssb worker``.

    This one runs each job in a local process of its own; `DaskDispatcher` hands them
    to a Dask cluster instead, with the same claims, heartbeats and recovery.

    Parameters
    ----------
    url : str
        Database URL, the same the API uses.
    slots : int
        Jobs run at the same time, each in its own process.
    max_attempts : int
        Process deaths a job survives before it fails with the reason.
    worker_memory_mb : int
        Address-space limit of a job process (0: none), set when it receives its job.
    """

    #: What `Job.executor` says of the jobs this dispatcher runs.
    executor = "process"

    def __init__(self, url: str, slots: int, max_attempts: int = 3,
                 worker_memory_mb: int = 0):
        self.url, self.slots, self.max_attempts = url, slots, max_attempts
        self.worker_memory_mb = worker_memory_mb
        self.engine = make_engine(url)
        self.sessions = make_sessionmaker(self.engine)
        self.name = f"{_HOST}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        #: Job id -> (its run, the claim's token).
        self.running: dict[str, tuple[object, str]] = {}
        #: Processes importing or waiting for a job, oldest (likeliest ready) first.
        self.spares: list[_Spare] = []
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._context = multiprocessing.get_context("spawn")
        self._last_heartbeat = 0.0
        self._spares_after = 0.0
        # At interpreter exit multiprocessing joins every non-daemon child; spares wait
        # for a job forever unless their pipe closes, so a dispatcher that was never
        # stopped would hang the exit. Closing the pipes first lets them leave.
        multiprocessing.util.Finalize(self, _close_pipes, args=(self.spares,), exitpriority=10)

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> None:
        self.recover(startup=True)
        self._thread = threading.Thread(target=self.loop, name="mdssb-dispatcher", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop claiming, stop every process and put the running jobs back in the queue."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        for job_id, (run, token) in list(self.running.items()):
            self._halt(run)
            self._give_back(job_id, token)
        self.running.clear()
        for spare in self.spares:
            spare.assignments.close()
            _end(spare.process)
        self.spares.clear()
        self.engine.dispose()

    def _give_back(self, job_id: str, token: str) -> None:
        """Put a claimed job back in the queue; not the job's fault, so no attempt."""
        with transaction(self.sessions) as session:
            session.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                              Job.status == "running")
                            .values(status="queued", worker=None, attempts=Job.attempts - 1))

    def wake(self) -> None:
        """Look for queued jobs now instead of at the next poll (one was just submitted)."""
        self._wake.set()

    def loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # the loop must outlive a database hiccup
                log.exception("dispatcher tick failed")
            self._wake.wait(_POLL_S)
            self._wake.clear()

    def tick(self) -> None:
        self.reap()
        self.cancel()
        if time.monotonic() - self._last_heartbeat > _HEARTBEAT_S:
            self.heartbeat()
            self.recover()
        while len(self.running) < self.slots and not self._stop.is_set():
            if not self.claim():
                break
        self.replenish()

    # -- steps --------------------------------------------------------------------------

    def claim(self) -> bool:
        # The process comes first: if it cannot be started, no job is left claimed.
        spare = self._take_spare()
        if spare is None:
            if not self._any_queued():
                return False
            spare = self._spawn()  # a cold start, as slow as a job's start used to be
        token = self._new_token()
        job_id = self._take_job(token)
        if job_id is None:
            self.spares.insert(0, spare)
            return False
        try:
            spare.assignments.send((job_id, token))
        except OSError:
            # It died in the instant since it was taken; reap() sees it and retries.
            log.warning("job %s: its process (pid %s) was gone", job_id, spare.process.pid)
        spare.assignments.close()
        spare.process.name = f"mdssb-job-{job_id[:8]}"
        self.running[job_id] = (spare.process, token)
        log.info("job %s claimed by %s (pid %s)", job_id, token, spare.process.pid)
        return True

    def _new_token(self) -> str:
        """A claim: this dispatcher and the attempt."""
        return f"{self.name}:{uuid.uuid4().hex[:8]}"

    def _take_job(self, token: str) -> str | None:
        """Mark the oldest queued job running under ``token``; its id, or None."""
        with transaction(self.sessions) as session:
            query = select(Job.id).where(Job.status == "queued").order_by(Job.created_at,
                                                                          Job.id).limit(1)
            if session.bind.dialect.name == "postgresql":
                query = query.with_for_update(skip_locked=True)
            job_id = session.scalar(query)
            if job_id is not None:
                now = clock.now()
                session.execute(update(Job).where(Job.id == job_id, Job.status == "queued")
                                .values(status="running", worker=token, node=None,
                                        executor=self.executor,
                                        attempts=Job.attempts + 1, started_at=now,
                                        heartbeat_at=now, error=None))
            return job_id

    def replenish(self) -> None:
        """Drop spares that died without a job; start one for every free slot."""
        for spare in [s for s in self.spares if not s.process.is_alive()]:
            self._drop(spare)
        while (len(self.spares) < self.slots - len(self.running) and not self._stop.is_set()
               and time.monotonic() >= self._spares_after):
            self.spares.append(self._spawn())

    def _take_spare(self) -> _Spare | None:
        """The oldest live spare, if any."""
        while self.spares:
            spare = self.spares.pop(0)
            if spare.process.is_alive():
                return spare
            self._drop(spare)
        return None

    def _any_queued(self) -> bool:
        query = select(Job.id).where(Job.status == "queued").limit(1)
        with transaction(self.sessions, read_only=True) as session:
            return session.scalar(query) is not None

    def _spawn(self) -> _Spare:
        receiver, sender = self._context.Pipe(duplex=False)
        process = self._context.Process(
            target=_spare_main, args=(receiver, self.url, os.getpid(), self.worker_memory_mb),
            name="mdssb-spare", daemon=False)
        process.start()
        receiver.close()  # the child has its own copy
        return _Spare(process, sender)

    def _drop(self, spare: _Spare) -> None:
        spare.process.join()
        spare.assignments.close()
        log.warning("a spare job process (pid %s) exited with code %s before it had a job",
                    spare.process.pid, spare.process.exitcode)
        self._spares_after = time.monotonic() + _SPARE_BACKOFF_S

    def reap(self) -> None:
        for job_id, (run, token) in list(self.running.items()):
            if self._alive(run):
                continue
            del self.running[job_id]
            reason = self._lost(run)
            if reason is not None:
                self._retry_or_fail(job_id, token, reason)

    # What a run is differs by executor: here a process; `DaskDispatcher`, a future.

    @staticmethod
    def _alive(run: BaseProcess) -> bool:
        return run.is_alive()

    @staticmethod
    def _lost(run: BaseProcess) -> str | None:
        """Why an ended run ended without its job settled; None when it was settled."""
        run.join()
        if run.exitcode == 0:
            return None
        return (f"worker process died (exit code {run.exitcode}"
                f"{', killed, e.g. out of memory' if run.exitcode < 0 else ''})")

    @staticmethod
    def _halt(run: BaseProcess) -> None:
        _end(run)

    def _retry_or_fail(self, job_id: str, token: str | None, reason: str) -> None:
        with transaction(self.sessions) as session:
            job = session.get(Job, job_id)
            if job is None or job.status != "running" or (token and job.worker != token):
                return
            if job.error:  # the process said why before it died
                reason = f"{job.error} ({reason})"
            if job.attempts >= self.max_attempts:
                job.status, job.finished_at = "failed", clock.now()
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
            run, token = self.running.pop(job_id)
            self._halt(run)
            with transaction(self.sessions) as session:
                session.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                                  Job.status == "running")
                                .values(status="cancelled", finished_at=clock.now()))

    def heartbeat(self) -> None:
        self._last_heartbeat = time.monotonic()
        if not self.running:
            return
        with transaction(self.sessions) as session:
            session.execute(update(Job).where(
                Job.worker.in_([token for _, token in self.running.values()]),
                Job.status == "running").values(heartbeat_at=clock.now()))

    def recover(self, startup: bool = False) -> None:
        """Re-queue running jobs whose dispatcher died or whose lease ran out."""
        mine = {token for _, token in self.running.values()}
        with transaction(self.sessions) as session:
            rows = session.execute(select(Job.id, Job.worker, Job.heartbeat_at).where(
                Job.status == "running")).all()
        stale = clock.now() - LEASE
        for job_id, worker, beat in rows:
            if worker in mine:
                continue
            if _owner_gone(worker) or beat is None or beat < stale:
                self._retry_or_fail(job_id, worker, "the worker running it was lost "
                                    "(service or worker killed)")


def make_dispatcher(settings) -> Dispatcher:
    """The dispatcher ``MDSSB_EXECUTOR`` asks for: the local pool or a Dask cluster."""
    if settings.executor == "process":
        return Dispatcher(settings.url, settings.workers, settings.max_attempts,
                          settings.worker_memory_mb)
    from service.jobs.dask_executor import DaskDispatcher  # only with the dask extra installed

    return DaskDispatcher(settings.url, settings.workers, settings.max_attempts,
                          scheduler=settings.executor)


# -- the job process ----------------------------------------------------------------------


def _spare_main(assignments: Connection, url: str, parent_pid: int, memory_mb: int) -> None:
    """Entry point of a spawned job process: get ready, wait for one job, run it, exit.

    Parameters
    ----------
    assignments : Connection
        Receives ``(job_id, token)``, once; end of file means there will be no job.
    url : str
        The database.
    parent_pid : int
        The dispatcher's process; this one exits when that one is gone.
    memory_mb : int
        Address-space limit for the job (0: none).
    """
    # Importing this module (to unpickle the target) did the heavy imports; the engine
    # imports the database driver too, and mapper configuration is done once here.
    _watch_parent(parent_pid)
    _keep_freed_memory()
    engine = make_engine(url)
    configure_mappers()
    try:
        job_id, token = assignments.recv()
    except EOFError:
        engine.dispose()
        return
    finally:
        assignments.close()
    if memory_mb:
        # Only now: the limit is the job's, and the imports count in it as they always
        # did (a spare that hit it while waiting would die with no job to blame).
        import resource

        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    try:
        run_job(engine, job_id, token, memory_mb)
    finally:
        engine.dispose()


class Superseded(Exception):
    """The job was cancelled or handed to another claim while it computed."""


@dataclass
class LocalExecutor:
    """How a job in its own process computes: chunk after chunk, sweeps on a pool."""

    sessions: object
    #: Errors that mean the executor lost work (retried), not that the job is wrong: a
    #: sweep's pool process killed (out of memory, say), as its job process would be.
    retryable = (BrokenProcessPool,)

    def features(self, ids: list[str], params: JobParams):
        for lo in range(0, len(ids), CHUNK):
            yield load_chunk_features(self.sessions, ids[lo:lo + CHUNK], params)

    #: Shards one after the other, in this process.
    map = staticmethod(map)

    def sweep_map(self, function, *iterables):
        items = list(zip(*iterables, strict=True))
        workers = min(len(items), len(os.sched_getaffinity(0)))
        if workers < 2:
            return map(function, *iterables)
        # Its processes leave with the job's: a cancelled sweep stops whole.
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_watch_parent, initargs=(os.getpid(),)) as pool:
            return list(pool.map(function, *iterables))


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
        with transaction(sessions) as s:
            done = s.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                               Job.status == "running")
                             .values(progress=round(fraction, 4), heartbeat_at=clock.now()))
        if done.rowcount == 0:
            raise Superseded(job_id)

    return progress


def lock_job(session, job_id: str) -> None:
    """Hold the job's row until the transaction ends (PostgreSQL; SQLite has one writer
    at a time anyway), so that a claim checked next stays true while it writes."""
    if session.bind.dialect.name == "postgresql":
        session.execute(text("SELECT 1 FROM jobs WHERE id = :id FOR UPDATE"), {"id": job_id})


def claimed_job(session, job_id: str, token: str) -> Job | None:
    """The job if it is still running under this claim."""
    job = session.get(Job, job_id)
    if job is None or job.worker != token or job.status != "running":
        return None
    return job


def run_job(engine: Engine, job_id: str, token: str, memory_mb: int = 0,
            executor=None) -> None:
    """Compute a claimed job, then write its result atomically.

    Parameters
    ----------
    engine : Engine
    job_id, token : str
        The job and the claim it runs under.
    memory_mb : int
        The process's address-space limit, for the message when it is hit.
    executor : LocalExecutor or a Dask one
        Where the chunks, shards and sweep points compute (default: this process).
    """
    sessions = make_sessionmaker(engine)
    executor = executor or LocalExecutor(sessions)
    try:
        # A reader: on SQLite a writer's lock held while the samples are read would
        # stall every upload and progress write for as long.
        with transaction(sessions, read_only=True) as session:
            job = claimed_job(session, job_id, token)
            if job is None:
                return
            kind, params = job.kind, JobParams.model_validate(job.params)
            grid = SweepGrid.model_validate(job.grid) if kind == "sweep" else None
            filter = JobFilter.model_validate(job.filter).model_dump(exclude_none=True)
            ids = queries.matching_extraction_ids(session, filter)
        try:
            fields = compute(kind, params, grid, ids, executor.features(ids, params),
                             progress_writer(sessions, job_id, token), executor.map,
                             executor.sweep_map)
            table = Sweep if kind == "sweep" else Library
        except ValueError as exc:  # the job's own input: retrying cannot help
            _finish(sessions, job_id, token, status="failed", error=str(exc))
            return
        except Superseded:
            return
        with transaction(sessions) as session:
            lock_job(session, job_id)
            job = claimed_job(session, job_id, token)
            if job is None:
                return  # cancelled or handed to another worker meanwhile: write nothing
            result = table(job_id=job_id, **fields)
            session.add(result)
            session.flush()
            if table is Sweep:
                job.sweep_id = result.id
            else:
                job.library_id = result.id
            job.status, job.progress, job.finished_at = "succeeded", 1.0, clock.now()
    except MemoryError:
        # Like any crash: record why, then exit non-zero so the dispatcher decides
        # whether another attempt is due.
        with transaction(sessions) as session:
            session.execute(update(Job).where(Job.id == job_id, Job.worker == token)
                            .values(error=f"out of memory (limit {memory_mb or 'none'} MB)"))
        if isinstance(executor, LocalExecutor):
            os._exit(75)
        raise
    except executor.retryable:
        raise  # the executor lost part of the work, not the job's fault: its dispatcher retries
    except Exception as exc:
        log.exception("job %s failed", job_id)
        _finish(sessions, job_id, token, status="failed",
                error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=5)}")


def _finish(sessions, job_id: str, token: str, status: str, error: str) -> None:
    with transaction(sessions) as session:
        session.execute(update(Job).where(Job.id == job_id, Job.worker == token,
                                          Job.status == "running")
                        .values(status=status, error=error[:10_000], finished_at=clock.now()))


def _keep_freed_memory() -> None:
    """Have glibc's malloc keep freed memory for reuse instead of handing it back.

    By default glibc maps each large block afresh and unmaps it when freed, and trims
    the heap, so numpy's many short-lived arrays fault their pages in again and again
    until its adaptive threshold has grown, which a long-lived process reaches and a
    fresh one does not. A job process lives for one job and gives everything back when it
    exits: keeping freed memory took a third of the page faults and about 0.4 s off a
    paper-scale job, for 2 % more peak memory. Without glibc (no ``mallopt``), nothing
    changes.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    # Both together: setting either one alone turns the adaptive threshold off.
    mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)
    mallopt(_M_TRIM_THRESHOLD, -1)


def _watch_parent(parent_pid: int) -> None:
    """Exit when the dispatcher that started this process is gone (killed with -9)."""

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(70)
            time.sleep(1.0)

    threading.Thread(target=watch, name="mdssb-parent-watch", daemon=True).start()
