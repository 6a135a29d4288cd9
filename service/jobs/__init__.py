"""MDSSB jobs: what a job is asked (`params`), its work (`compute`), running one claimed
job (`runner`), and the dispatchers that claim jobs from the table (`dispatcher`): a
local process pool (`process`) or a Dask cluster (`dask_executor`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from service.jobs.dispatcher import Dispatcher
    from service.settings import Settings


def make_dispatcher(settings: Settings) -> Dispatcher:
    """The dispatcher ``MDSSB_EXECUTOR`` asks for: the local pool or a Dask cluster."""
    # Each executor is imported once chosen: the Dask one needs the optional
    # ``distributed``, and a Dask worker, which imports this package, runs no pool.
    if settings.executor == "process":
        from service.jobs.process import ProcessDispatcher

        return ProcessDispatcher(settings.url, settings.workers, settings.max_attempts,
                                 settings.worker_memory_mb)
    from service.jobs.dask_executor import DaskDispatcher

    return DaskDispatcher(settings.url, settings.workers, settings.max_attempts,
                          scheduler=settings.executor)
