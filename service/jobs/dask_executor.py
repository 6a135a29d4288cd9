"""Jobs on a Dask cluster: ``MDSSB_EXECUTOR=tcp://host:port`` (a ``distributed`` scheduler).

`DaskDispatcher` claims jobs as every dispatcher does (`service.jobs.dispatcher`) and
submits one Dask task for each (`run_on_dask`), which runs the job on a Dask worker.

- **A lost Dask worker.** The scheduler runs the task again on another worker (its own
  retry, up to ``distributed.scheduler.allowed-failures``); the new run sees that the
  claim was already started (`Job.node` set) and counts an attempt. When the scheduler
  gives up (``KilledWorker``), the dispatcher re-queues or fails the job as for a dead
  process.
- **A lost scheduler.** The client cancels every future; the dispatcher re-queues those
  jobs and claims nothing until it is connected again. A run still computing on a
  worker that outlived the scheduler can write nothing: its claim is gone.
- **Cancel.** The future is cancelled; the sub-tasks not yet done are cancelled too once
  the job's task sees that the job is no longer its claim's.

Inside a job the work fans out over the cluster from the job's task (`worker_client`):
each chunk of extractions is read and preprocessed by a task of its own (workers read
the database themselves, so samples never pass through the scheduler), then the shards
of a sharded fit, or the points of a sweep, run as tasks too.

Dask workers preload this module (``--preload service.jobs.dask_executor``), and the
task functions are pickled by reference: they stay at module level here.
"""

from __future__ import annotations

import functools
import logging
import time
from concurrent.futures import CancelledError
from dataclasses import dataclass

from distributed import Client, Future, as_completed, get_worker, worker_client
from distributed.scheduler import KilledWorker
from sqlalchemy.orm import sessionmaker

from service import clock
from service.jobs.compute import CHUNK
from service.jobs.dispatcher import Dispatcher
from service.jobs.params import JobParams
from service.jobs.runner import Superseded, check_claim, load_chunk_features, run_job
from service.store import queries
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.states import JobState

log = logging.getLogger("mdssb.jobs.dask")

#: How long to wait for the scheduler when connecting, and between tries when it is down.
_CONNECT_TIMEOUT_S = 5.0
_RECONNECT_EVERY_S = 2.0


class DaskDispatcher(Dispatcher):
    """Claims jobs from the table and runs each as a task on a Dask cluster.

    Parameters
    ----------
    url : str
        The database; Dask workers must reach it too (they read the samples).
    slots : int
        Jobs submitted to the cluster at the same time.
    max_attempts : int
        Lost runs (dead workers, lost scheduler) a job survives before it fails.
    scheduler : str
        The scheduler's address, ``tcp://host:port``.
    """

    executor = "dask"

    def __init__(self, url: str, slots: int, max_attempts: int = 3, *, scheduler: str):
        super().__init__(url, slots, max_attempts)
        self.scheduler = scheduler
        self.client: Client | None = None
        self._next_connect = 0.0

    def stop(self) -> None:
        """Stop as every dispatcher does, then close the client."""
        super().stop()
        if self.client is not None:
            self.client.close(timeout=5)
            self.client = None

    def _connected(self) -> Client | None:
        """The client when it is connected, else None (and a new try now and then)."""
        if self.client is not None and self.client.status == "running":
            return self.client
        if self.client is not None and self.client.status == "connecting":
            return None  # reconnecting by itself
        if time.monotonic() < self._next_connect:
            return None
        self._next_connect = time.monotonic() + _RECONNECT_EVERY_S
        if self.client is not None:
            self.client.close(timeout=1)
            self.client = None
        try:
            self.client = Client(self.scheduler, timeout=_CONNECT_TIMEOUT_S,
                                 set_as_default=False)
        except (OSError, TimeoutError) as exc:
            log.warning("no Dask scheduler at %s (%s); trying again", self.scheduler, exc)
            return None
        log.info("connected to the Dask scheduler at %s", self.scheduler)
        return self.client

    def _ready(self) -> bool:
        client = self._connected()
        # A task submitted to a cluster without workers would wait, its job "running",
        # for as long as there are none; the job waits in the queue instead.
        return client is not None and bool(client.scheduler_info(n_workers=1)["workers"])

    def _start(self, job_id: str, token: str) -> Future:
        future = self.client.submit(run_on_dask, self.url, job_id, token, self.max_attempts,
                                    key=f"mdssb-job-{job_id}-{token.rsplit(':', 1)[1]}",
                                    pure=False)
        log.info("job %s claimed by %s, submitted to %s", job_id, token, self.scheduler)
        return future

    @staticmethod
    def _alive(run: Future) -> bool:
        return not run.done()

    @staticmethod
    def _lost(run: Future) -> str | None:
        if run.status == "finished":
            return None  # the task settled the job (or found it was no longer its own)
        if run.status == "cancelled":
            return "the Dask scheduler was lost"
        error = run.exception()
        if isinstance(error, KilledWorker):
            return f"the Dask workers running it died ({error})"
        return f"the Dask task failed: {type(error).__name__}: {error}"

    @staticmethod
    def _halt(run: Future) -> None:
        run.cancel()


@functools.lru_cache(maxsize=4)
def _sessions(url: str) -> sessionmaker:
    """One engine per database in each worker process, kept across tasks."""
    return make_sessionmaker(make_engine(url))


def run_on_dask(url: str, job_id: str, token: str, max_attempts: int) -> None:
    """The task of one job on a Dask worker: note where it runs, then compute it.

    A second run of the same claim means the worker of the first was lost (the
    scheduler ran the task again): it counts as an attempt, like a dead job process.
    """
    node = get_worker().address
    sessions = _sessions(url)
    with transaction(sessions) as session:
        queries.lock_job(session, job_id)
        job = queries.claimed_job(session, job_id, token)
        if job is None:
            return
        rerun = job.node is not None
        if rerun and job.attempts >= max_attempts:
            queries.finish_job(session, job_id, token, JobState.FAILED, clock.now(),
                               f"the Dask worker running it ({job.node}) was lost; gave up "
                               f"after {job.attempts} attempts")
            return
        queries.place_job(session, job_id, token, node, clock.now(), rerun)
    run_job(sessions, job_id, token, DaskExecutor(url, job_id, token))


def _chunk_on_dask(url: str, ids: list[str], params: dict):
    return load_chunk_features(_sessions(url), ids, JobParams.model_validate(params))


@dataclass
class DaskExecutor:
    """How a job's task computes on the cluster: every chunk, shard and point a task."""

    url: str
    job_id: str
    token: str
    #: A sub-task whose workers kept dying, or that the scheduler dropped: the job's
    #: task fails with it and its dispatcher re-queues the job (an attempt).
    retryable = (KilledWorker, CancelledError)

    def features(self, ids: list[str], params: JobParams):
        # The job's task leaves the worker's thread pool while it waits, so its own
        # tasks can run on its worker too.
        with worker_client() as client:
            futures = [client.submit(_chunk_on_dask, self.url, ids[lo:lo + CHUNK],
                                     params.model_dump(), pure=False)
                       for lo in range(0, len(ids), CHUNK)]
            # In order, so progress moves as chunks arrive; each future is let go once
            # read, so the cluster does not keep a second copy of the features.
            for k in range(len(futures)):
                future, futures[k] = futures[k], None
                yield future.result()
                del future

    def map(self, function, *iterables):
        """``function`` over the items as tasks, results in order; the tasks not yet
        done are cancelled once the job is no longer this claim's (cancelled, say)."""
        with worker_client() as client:
            futures = client.map(function, *iterables, pure=False)
            try:
                for _ in as_completed(futures):
                    check_claim(_sessions(self.url), self.job_id, self.token)
                return client.gather(futures)
            except Superseded:
                client.cancel(futures)
                raise

    sweep_map = map
