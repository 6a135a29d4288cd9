"""The durable job queue: the jobs table is the queue, a dispatcher claims from it.

A dispatcher (a thread in the service, or the whole of ``mdssb worker``) claims queued
jobs, up to its ``slots`` at a time, each under a token of its own (the claim, naming the
dispatcher and the attempt: `Job.claim`). It starts a run for each claimed job,
heartbeats them, and halts a run when its job is cancelled. When a run is lost, the job
goes back in the queue with the reason, or fails with it after ``max_attempts``. A run
writes its result and marks the job done in one transaction that only succeeds while
the claim is still its own (`service.jobs.runner`), so a run after a lost one can leave
neither half a result nor a second one.

- **A lost dispatcher** (the service or ``mdssb worker`` killed): another dispatcher
  re-queues its jobs once their heartbeat is older than `LEASE`, or at once when the
  claim names a process of this host that is gone.
- **Cancel.** The run is halted and the job marked cancelled at once; a run still
  computing somewhere stops at its next progress report (`service.jobs.runner.Superseded`).
- **Stop.** A dispatcher that stops halts its runs and puts their jobs back in the
  queue; that costs no attempt.

What a run is, is a subclass's: `service.jobs.process.ProcessDispatcher` runs each job
in a local process of its own, `service.jobs.dask_executor.DaskDispatcher` as a task on
a Dask cluster; `service.jobs.make_dispatcher` picks the one the settings ask for.
"""

from __future__ import annotations

import abc
import logging
import os
import socket
import threading
import time
import uuid
from datetime import timedelta
from typing import ClassVar

from service import clock
from service.store import queries
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.states import JobState

log = logging.getLogger("mdssb.jobs")

#: A running job whose heartbeat is older than this is presumed lost and re-queued.
LEASE = timedelta(seconds=30)
_POLL_S = 0.2
_HEARTBEAT_S = 2.0
_HOST = socket.gethostname()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _owner_gone(claim: str | None) -> bool:
    """Whether the dispatcher that made a claim is known to be dead (same host only)."""
    if not claim:
        return True
    host, _, rest = claim.partition(":")
    pid = rest.partition(":")[0]
    return host == _HOST and pid.isdigit() and not _pid_alive(int(pid))


class Dispatcher(abc.ABC):
    """Claims jobs from the table and runs them; one per service process or ``mdssb worker``.

    Parameters
    ----------
    url : str
        Database URL, the same the API uses.
    slots : int
        Jobs run at the same time.
    max_attempts : int
        Lost runs a job survives before it fails with the reason.
    """

    #: What `Job.executor` says of the jobs this dispatcher runs.
    executor: ClassVar[str]

    def __init__(self, url: str, slots: int, max_attempts: int = 3):
        self.url, self.slots, self.max_attempts = url, slots, max_attempts
        self.engine = make_engine(url)
        self.sessions = make_sessionmaker(self.engine)
        self.name = f"{_HOST}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        #: Job id -> (its run, the claim's token).
        self.running: dict[str, tuple[object, str]] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_heartbeat = 0.0

    # -- what a run is: the executor's ----------------------------------------------------

    def _ready(self) -> bool:
        """Whether a run could start now; asked once a job is queued, before claiming it."""
        return True

    @abc.abstractmethod
    def _start(self, job_id: str, token: str) -> object:
        """Start a run of a claimed job, and return it; raising leaves the job queued."""

    @abc.abstractmethod
    def _alive(self, run) -> bool:
        """Whether a run is still going."""

    @abc.abstractmethod
    def _lost(self, run) -> str | None:
        """Why an ended run ended without its job settled; None when it settled it."""

    @abc.abstractmethod
    def _halt(self, run) -> None:
        """Stop a run."""

    def replenish(self) -> None:  # noqa: B027 (optional: most executors need nothing)
        """Prepare what the next runs need, on every tick."""

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> None:
        self.recover()
        self._thread = threading.Thread(target=self.loop, name="mdssb-dispatcher", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop claiming, halt every run and put its job back in the queue."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        for job_id, (run, token) in list(self.running.items()):
            self._halt(run)
            self._give_back(job_id, token)
        self.running.clear()
        self.engine.dispose()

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
        """Claim the oldest queued job and start its run; whether one started."""
        # The queue first: it is asked on every tick, and `_ready` may ask a scheduler.
        with transaction(self.sessions, read_only=True) as session:
            if not queries.any_queued_job(session):
                return False
        if not self._ready():
            return False
        token = f"{self.name}:{uuid.uuid4().hex[:8]}"
        with transaction(self.sessions) as session:
            job_id = queries.claim_next_job(session, token, self.executor, clock.now())
        if job_id is None:
            return False
        try:
            run = self._start(job_id, token)
        except Exception as exc:  # nothing runs the job: it waits for the next claim
            self._give_back(job_id, token)
            log.warning("job %s back in the queue: could not start it (%s)", job_id, exc)
            return False
        self.running[job_id] = (run, token)
        return True

    def _give_back(self, job_id: str, token: str) -> None:
        with transaction(self.sessions) as session:
            queries.give_back_job(session, job_id, token)

    def reap(self) -> None:
        for job_id, (run, token) in list(self.running.items()):
            if self._alive(run):
                continue
            del self.running[job_id]
            reason = self._lost(run)
            if reason is not None:
                self._retry_or_fail(job_id, token, reason)

    def _retry_or_fail(self, job_id: str, token: str | None, reason: str) -> None:
        with transaction(self.sessions) as session:
            job = queries.claimed_job(session, job_id, token)
            if job is None:
                return
            if job.error:  # the run said why before it ended
                reason = f"{job.error} ({reason})"
            if job.attempts >= self.max_attempts:
                state = JobState.FAILED
                queries.finish_job(session, job_id, token, state, clock.now(),
                                   f"{reason}; gave up after {job.attempts} attempts")
            else:
                state = JobState.QUEUED
                queries.requeue_job(session, job_id, token, reason)
        log.warning("job %s: %s -> %s", job_id, reason, state)

    def cancel(self) -> None:
        if not self.running:
            return
        with transaction(self.sessions, read_only=True) as session:
            wanted = queries.cancel_requested(session, list(self.running))
        for job_id in wanted:
            run, token = self.running.pop(job_id)
            self._halt(run)
            with transaction(self.sessions) as session:
                queries.finish_job(session, job_id, token, JobState.CANCELLED, clock.now())

    def heartbeat(self) -> None:
        self._last_heartbeat = time.monotonic()
        if not self.running:
            return
        with transaction(self.sessions) as session:
            queries.heartbeat_jobs(session, [token for _, token in self.running.values()],
                                   clock.now())

    def recover(self) -> None:
        """Re-queue running jobs whose dispatcher died or whose lease ran out."""
        mine = {token for _, token in self.running.values()}
        with transaction(self.sessions, read_only=True) as session:
            rows = queries.running_claims(session)
        stale = clock.now() - LEASE
        for job_id, claim, beat in rows:
            if claim in mine:
                continue
            if _owner_gone(claim) or beat is None or beat < stale:
                self._retry_or_fail(job_id, claim, "the worker running it was lost "
                                    "(service or worker killed)")
