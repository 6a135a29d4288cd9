"""The local job pool: each job runs in a spawned process of its own.

`ProcessDispatcher` claims jobs as every dispatcher does (`service.jobs.dispatcher`)
and runs each in a process of its own, up to ``MDSSB_WORKERS`` at a time. It ends the
process when its job is cancelled; a process that dies costs its job an attempt.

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
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

from sqlalchemy.orm import configure_mappers, sessionmaker

from service.jobs.compute import CHUNK
from service.jobs.dispatcher import Dispatcher
from service.jobs.params import JobParams
from service.jobs.runner import load_chunk_features, run_job
from service.store.engine import make_engine, make_sessionmaker

log = logging.getLogger("mdssb.jobs")

#: After a spare died without a job, wait this long before starting spares again, so a
#: broken installation does not spawn processes in a loop (jobs still get cold ones).
_SPARE_BACKOFF_S = 10.0
#: glibc's ``mallopt`` parameters (malloc.h) and its largest mmap threshold (64-bit).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
#: How a job process that ran out of memory exits: non-zero, so its job is retried.
_EXIT_OUT_OF_MEMORY = 75
#: How a job process exits when its dispatcher is gone.
_EXIT_ORPHANED = 70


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


class ProcessDispatcher(Dispatcher):
    """Runs each claimed job in a local process of its own, started ahead as a spare.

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

    executor = "process"

    def __init__(self, url: str, slots: int, max_attempts: int = 3,
                 worker_memory_mb: int = 0):
        super().__init__(url, slots, max_attempts)
        self.worker_memory_mb = worker_memory_mb
        #: Processes importing or waiting for a job, oldest (likeliest ready) first.
        self.spares: list[_Spare] = []
        self._context = multiprocessing.get_context("spawn")
        self._spares_after = 0.0
        # At interpreter exit multiprocessing joins every non-daemon child; spares wait
        # for a job forever unless their pipe closes, so a dispatcher that was never
        # stopped would hang the exit. Closing the pipes first lets them leave.
        multiprocessing.util.Finalize(self, _close_pipes, args=(self.spares,), exitpriority=10)

    def stop(self) -> None:
        """Stop as every dispatcher does, then end the spares."""
        super().stop()
        for spare in self.spares:
            spare.assignments.close()
            _end(spare.process)
        self.spares.clear()

    def _start(self, job_id: str, token: str) -> BaseProcess:
        spare = self._take_spare() or self._spawn()
        try:
            spare.assignments.send((job_id, token))
        except OSError:
            # It died in the instant since it was taken; reap() sees it and retries.
            log.warning("job %s: its process (pid %s) was gone", job_id, spare.process.pid)
        spare.assignments.close()
        spare.process.name = f"mdssb-job-{job_id[:8]}"
        log.info("job %s claimed by %s (pid %s)", job_id, token, spare.process.pid)
        return spare.process

    @staticmethod
    def _alive(run: BaseProcess) -> bool:
        return run.is_alive()

    @staticmethod
    def _lost(run: BaseProcess) -> str | None:
        run.join()
        if run.exitcode == 0:
            return None
        return (f"worker process died (exit code {run.exitcode}"
                f"{', killed, e.g. out of memory' if run.exitcode < 0 else ''})")

    @staticmethod
    def _halt(run: BaseProcess) -> None:
        _end(run)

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
        # Only now: the limit is the job's (the imports count in it), and a spare that
        # hit it while waiting would die with no job to blame.
        import resource

        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    sessions = make_sessionmaker(engine)
    try:
        run_job(sessions, job_id, token, LocalExecutor(sessions), memory_mb)
    except MemoryError:
        # The job holds the reason; exit at once, without the interpreter's teardown,
        # and non-zero, so its dispatcher decides whether another attempt is due.
        os._exit(_EXIT_OUT_OF_MEMORY)
    finally:
        engine.dispose()


@dataclass
class LocalExecutor:
    """How a job in its own process computes: chunk after chunk, sweeps on a pool."""

    sessions: sessionmaker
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
                os._exit(_EXIT_ORPHANED)
            time.sleep(1.0)

    threading.Thread(target=watch, name="mdssb-parent-watch", daemon=True).start()
