"""The FastAPI application: settings, storage, routers, and start-up."""

from __future__ import annotations

import asyncio
import gc
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool

from service.api import access_log, errors
from service.api.body_guard import BodyGuard, LoopbackGuard
from service.api.deps import live_session_of, token_hash
from service.api.forwarding import Forwarder
from service.api.limits import StreamSlots
from service.api.routers import (
    extractions,
    health,
    jobs,
    libraries,
    live,
    me,
    sessions,
    sweeps,
    teeth,
)
from service.jobs import make_dispatcher
from service.live.bridge import LiveBridge
from service.live.processes import LabellingProcesses
from service.memory import Trimmer
from service.settings import Settings
from service.store import migrate
from service.store.engine import make_engine, make_sessionmaker
from service.web import install as install_web

log = logging.getLogger("mdssb.service")


def _session_state(sessions, token: str):
    """The state of the live session ``token`` is of, or None."""
    found = live_session_of(sessions, token_hash(token))
    return None if found is None else found[1]


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        access_log.install()
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        await run_in_threadpool(migrate.upgrade, settings.url)
        app.state.readiness["migrations"] = True
        bridge = LiveBridge(settings, app.state.sessions)
        await run_in_threadpool(bridge.start)
        app.state.live = bridge
        labellers = None
        if settings.labelling_processes > 1 and settings.instance_name is None:
            labellers = LabellingProcesses(settings, app.state.sessions, bridge.name)
            bridge.owned.supervised = lambda: labellers.running
        app.state.labellers = labellers
        app.state.forwarder = Forwarder(bridge.name, labellers)
        dispatcher, trimmer = None, Trimmer()
        try:  # from here on, a failure must still close the Zenoh session
            app.state.readiness["zenoh"] = True
            if labellers is not None:
                labellers.start()
            if settings.workers:
                dispatcher = make_dispatcher(settings)
                dispatcher.start()
            app.state.dispatcher = dispatcher
            trimmer.start()
            # What start-up made (modules, the app, caches) lives as long as the process:
            # kept out of the cyclic collector, later collections stay short.
            gc.freeze()
            yield
        finally:
            app.state.readiness["zenoh"] = False
            trimmer.stop()
            # Each process stores its own sessions: all of them stop at once.
            await asyncio.gather(run_in_threadpool(bridge.stop), *(
                [run_in_threadpool(labellers.stop)] if labellers is not None else []))
            await app.state.forwarder.aclose()
            if dispatcher is not None:
                await run_in_threadpool(dispatcher.stop)
            app.state.engine.dispose()

    app = FastAPI(
        title="MDSSB service",
        version="0.1.0",
        description="Movement primitives of tooth extraction: an expert library, MDSSB jobs "
                    "over it, and live feedback for students.",
        lifespan=lifespan,
        # Served by service.web from the package: FastAPI's own would load from a CDN.
        docs_url=None, redoc_url=None,
    )
    app.state.settings = settings
    app.state.engine = make_engine(settings.url)
    app.state.sessions = make_sessionmaker(app.state.engine)
    app.state.readiness = {"migrations": False, "zenoh": False}
    app.state.live = None
    app.state.labellers = None
    app.state.streams = StreamSlots()  # event streams open here, per caller
    errors.install(app)
    for module in (health, me, teeth, extractions, jobs, libraries, sweeps, sessions, live):
        app.include_router(module.router)
    install_web(app)
    app.add_middleware(
        BodyGuard, token_roles=settings.token_roles,
        session_token=lambda token: _session_state(app.state.sessions, token),
        upload_limit=settings.max_body_bytes, limit=settings.max_request_bytes)
    if not settings.token_roles:
        # Outermost: a request from a page elsewhere is refused before anything else.
        app.add_middleware(LoopbackGuard)
    return app
