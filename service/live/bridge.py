"""The live bridge: the service's one Zenoh session and the threads behind it.

`LiveBridge` is what the REST routes and the app's life cycle see of the live path
(docs/live.md, "How it runs"). It composes

- `transport.Transport`: the Zenoh session, its subscriber and publishing;
- `ownership.OwnedSessions`: the sessions this instance labels (the ones started here
  and the ones it took over from an instance that is gone) and their takeover and
  release; its `ownership.Presence` heartbeats on a thread of its own;
- `labelling.LabellingLoop`: the tick that labels them;
- `storage.Storage`: the writes of their rows, counts and ends;
- `idle.IdleSessions`: the end of the sessions that took no sample for
  ``MDSSB_SESSION_IDLE_S``.

Four threads, none of them Zenoh's own:

- *drain* (`Transport.drain`) blocks on the subscriber's bounded FIFO channel and moves
  every message to an unbounded in-process queue at once, so Zenoh's channel never
  fills and drops;
- *work* (`LabellingLoop.run`) takes what the queue holds every few milliseconds,
  decodes it, hands rows to each session's `SessionCore` and publishes the events and
  feedback;
- *store* (`Storage.run`) writes the rows received since its last pass, and the
  counts, every second, so a rig that reconnects after a restart resends from
  ``last_seq``; then it ends the sessions that are idle (`IdleSessions.sweep`).
- *send* (`Transport.send`) puts the events and feedback the others queued, so that a
  peer that stops reading holds up nobody's labelling.

Zenoh is only called from these threads and from request handlers, never from a
Zenoh callback. Job processes are spawned, so they never inherit this session.

Locks: `OwnedSessions.lock` guards which sessions are labelled and known, and no
session's lock (`SessionCore.lock`) is waited for while it is held; only the work
thread ever holds more than one session's lock, while it labels them in one batch.
"""

from __future__ import annotations

import logging
import threading
import time
from functools import partial

from sqlalchemy.orm import Session

from mdssb import analysis, teeth
from service.live import ownership
from service.live.core import MAX_SAMPLES, SessionCore, SessionSetup
from service.live.idle import IdleSessions
from service.live.labelling import LabellingLoop
from service.live.ownership import OwnedElsewhere, OwnedSessions, Presence
from service.live.storage import Storage
from service.live.timing import Busy
from service.live.transport import Transport
from service.store import queries
from service.store.engine import transaction
from service.store.library_models import library_models
from service.store.models import LiveSession

__all__ = ["Admission", "LiveBridge", "new_core"]

log = logging.getLogger("mdssb.live")

#: Longest wait of an end for the samples that arrived before it (`LabellingLoop.catch_up`):
#: longer than any backlog admission lets build up, shorter than a forwarded request's
#: timeout.
END_CATCH_UP_S = 10.0
#: The live path is full when, over the last seconds (`timing.Load`), its work thread was
#: busy this fraction of the time, or 1% of the messages waited this long for it: past
#: either, the label delay of the sessions it has grows beyond their look-ahead + 100 ms.
FULL_DUTY = 0.85
FULL_LAG_S = 0.1
#: Below this many active sessions a busy or late loop is not a matter of sessions (a
#: job, a pause of the host), and only ``MDSSB_LIVE_MAX_SESSIONS`` refuses a start.
MEASURED_FROM = 10
#: ``Retry-After`` of a start refused because the live path is full: the time over which
#: its load is measured, so a retry sees a new measure.
FULL_RETRY_AFTER_S = 5


class Admission(Exception):
    """A new session cannot be labelled here now: ``reason`` names what is full,
    ``setting`` the setting that bounds it (None for a measured load), and
    ``retry_after`` the seconds before asking again."""

    def __init__(self, reason: str, setting: str | None, retry_after: float):
        super().__init__(reason)
        self.reason, self.setting, self.retry_after = reason, setting, retry_after


class LiveBridge:
    """The Zenoh side of the service; one per service process.

    Parameters
    ----------
    settings : Settings
    sessions : sessionmaker
        The service's database sessions.
    """

    def __init__(self, settings, sessions):
        self.settings = settings
        self.db = sessions
        #: This instance's name, the owner recorded with the sessions it labels.
        self.name = settings.instance_name or ownership.new_name()
        #: Seconds spent per stage since start, to say where the time goes.
        self.busy = Busy()
        self.transport = Transport(settings, self.busy)
        #: Payloads are sealed with each session's token (service.live.sealing) whenever
        #: the service has tokens; plain on an open loopback service.
        self.sealed = bool(settings.token_roles)
        self._build = partial(new_core, sealed=self.sealed,
                              max_samples=settings.session_max_samples)
        self.owned = OwnedSessions(sessions, self.name, build=self._build, on_drop=self._drop)
        self.presence = Presence(sessions, self.name, settings.api_url,
                                 on_beat=self._on_beat)
        self.labelling = LabellingLoop(
            self.transport.inbox, self.owned, self.transport.publish, self.busy,
            sealed=self.sealed,
            alone=settings.zenoh_mode == "router" and not settings.zenoh_connect.strip())
        self.storage = Storage(sessions, self.owned, self.busy)
        self.idle = IdleSessions(sessions, self.owned, settings.session_idle_s, self.end)
        self._stop = threading.Event()
        #: Set once work and store have stopped: the send thread empties its queue, ends.
        self._sent = threading.Event()
        self._ends_lock = threading.Lock()
        self._listening = threading.Lock()
        #: Per session being ended: its lock and how many ends hold or wait for it.
        self._ending: dict[str, tuple[threading.Lock, int]] = {}
        self._threads: list[threading.Thread] = []

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> None:
        self.transport.open()
        # Registered before the subscriber exists: a session taken over because its
        # samples came must not belong to an instance without a row.
        self.presence.start(self.endpoints)
        self.owned.load()
        self.transport.subscribe()
        self.listen_ros()
        for name, target, args in (("drain", self.transport.drain, ()),
                                   ("work", self.labelling.run, (self._stop,)),
                                   ("store", self.storage.run, (self._stop, self.idle.sweep)),
                                   ("send", self.transport.send, (self._sent,))):
            thread = threading.Thread(target=target, args=args, name=f"mdssb-live-{name}",
                                      daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("zenoh %s session listening on %s", self.settings.zenoh_mode,
                 self.endpoints or "nothing")

    def stop(self) -> None:
        """Store what is pending and close the Zenoh session (an open one hangs exit)."""
        self._stop.set()
        for thread in self._threads[1:3]:  # work and store, which may still publish
            thread.join(timeout=10)
        self._sent.set()  # then what they published is sent
        for thread in self._threads[3:]:
            thread.join(timeout=10)
        try:
            self.store()
        finally:
            try:
                # After the last store: whoever takes a session over finds every row.
                self.presence.stop()
            except Exception:  # the row goes stale instead; the lease ends it
                log.exception("could not delete the row of instance %s", self.name)
            self.transport.close()  # ends the drain thread's recv
            if self._threads:
                self._threads[0].join(timeout=5)
            self._threads = []

    def store(self) -> None:
        """Write every session's new rows and counts now."""
        self.storage.store()

    def _on_beat(self) -> None:
        self.owned.release_lost()
        self.listen_ros()

    def listen_ros(self) -> None:
        """Take the messages of the ROS 2 keys of every active ROS-fed session, whichever
        instance labels it (docs/ros2.md): messages that come here for a session whose
        owner is gone take it over, as sample rows do. Read at start, after every
        heartbeat, and when a session here starts or ends."""
        # One reading applied at a time: an older one applied after a newer one would
        # drop the keys of the session that started in between.
        with self._listening:
            with transaction(self.db, read_only=True) as db:
                active = queries.active_ros_sessions(db)
            routes = {ros[f"{kind}_key"]: (session_id, kind)
                      for session_id, ros in active.items() for kind in ("pose", "wrench")}
            for session_id in active:
                self.owned.expect(session_id)
            self.labelling.ros_routes = routes  # replaced whole: the work thread reads it
            self.transport.listen_ros(set(routes))

    # -- state, for GET /v1/live ----------------------------------------------------------

    @property
    def endpoints(self) -> list[str]:
        """Where rigs connect: this instance's Zenoh listen endpoints."""
        return self.transport.endpoints

    @property
    def is_open(self) -> bool:
        return self.transport.is_open

    @property
    def active_count(self) -> int:
        return len(self.owned)

    @property
    def stats(self) -> dict[str, int]:
        """Messages and samples taken, those no session here could use, and the events
        not sent because nothing was being sent (``unsent_messages``)."""
        return {**self.labelling.stats, "unsent_messages": self.transport.dropped}

    @property
    def load(self) -> dict[str, float | int | bool]:
        """What admission reads (`admit`): active sessions and their cap, and how busy
        the work thread is and how long messages waited for it over the last seconds."""
        load = self.labelling.load
        return {"active_sessions": self.active_count,
                "max_sessions": self.settings.live_max_sessions,
                "duty": round(load.duty, 3), "lag_s": round(load.lag_s, 4),
                "full": self._full() is not None}

    def admit(self) -> None:
        """Raise `Admission` when this instance cannot take one more session: it labels
        ``MDSSB_LIVE_MAX_SESSIONS``, or its live path is measured full (`FULL_DUTY`,
        `FULL_LAG_S`), so that the sessions it has keep every sample and their delay."""
        reason = self._full()
        if reason is not None:
            raise reason

    def _full(self) -> Admission | None:
        active, cap = self.active_count, self.settings.live_max_sessions
        if active >= cap:
            return Admission(f"this instance labels {active} live sessions, the most it "
                             "takes (MDSSB_LIVE_MAX_SESSIONS); one frees when a session "
                             "ends", "live_max_sessions", FULL_RETRY_AFTER_S * 2)
        load = self.labelling.load
        if active >= MEASURED_FROM and (load.duty >= FULL_DUTY or load.lag_s >= FULL_LAG_S):
            return Admission(f"the live path of this instance is full with {active} "
                             f"sessions (busy {load.duty:.0%} of the time, 1% of the samples "
                             f"waited {load.lag_s * 1000:.0f} ms or more); the sessions it "
                             "labels keep every sample and their delay", None, FULL_RETRY_AFTER_S)
        return None

    def take_lag(self) -> float:
        """The longest wait of a message between arrival and labelling since the last
        call."""
        return self.labelling.take_lag()

    # -- sessions, for the REST routes ----------------------------------------------------

    def prepare(self, db: Session, row: LiveSession) -> SessionCore:
        """The core of a new session, its library read in the caller's transaction
        ``db`` (raises mdssb.InputError for a bad tooth frame).

        Never in a transaction of its own: a request that holds SQLite's write lock and
        waits for a second pooled connection deadlocks with the writers that hold the
        others and wait for that lock, until the busy timeout (30 s)."""
        return self._build(db, row)

    def register(self, session_id: str, core: SessionCore) -> None:
        """Start labelling a session whose row is committed."""
        self.owned.register(session_id, core)
        if core.ros is not None:
            self.listen_ros()

    def reseal(self, session_id: str, token_hash: str) -> None:
        """Seal a session labelled here with the keys of its new token (a repeated start
        gives one); an instance that rebuilds it reads the new one from its row."""
        core = self.owned.snapshot().get(session_id)
        if core is not None and self.sealed:
            with core.lock:
                core.reseal(bytes.fromhex(token_hash))

    def expect(self, session_id: str) -> None:
        """Take the samples of an active session this bridge did not know of (and the
        session, if its owner is gone) when they come."""
        self.owned.expect(session_id)

    def get(self, session_id: str) -> SessionCore | None:
        """The core of an active session this instance owns, rebuilt from storage after
        a restart or when its owner is gone.

        Raises
        ------
        OwnedElsewhere
            Another live instance owns the session.
        """
        return self.owned.get(session_id)

    def end(self, session_id: str) -> SessionCore | None:
        """Label to the end, publish the last events, store everything and the summary.

        One end of a session at a time (a REST end and the idle sweep may meet): the
        second finds it ended, or, if the first could not store it, tries again.
        """
        with self._ends_lock:
            lock, waiting = self._ending.get(session_id, (threading.Lock(), 0))
            self._ending[session_id] = (lock, waiting + 1)
        try:
            with lock:
                return self._end(session_id)
        finally:
            with self._ends_lock:
                lock, waiting = self._ending[session_id]
                if waiting == 1:
                    del self._ending[session_id]
                else:
                    self._ending[session_id] = (lock, waiting - 1)

    def _end(self, session_id: str) -> SessionCore | None:
        core = self.get(session_id)
        if core is None:
            return None
        # The samples that arrived before the end are the session's, even if the work
        # thread is behind: they are taken in before it is labelled to the end.
        if not self.labelling.catch_up(END_CATCH_UP_S):
            log.warning("session %s ends without the samples the work thread had not "
                        "reached within %g s", session_id, END_CATCH_UP_S)
        with core.lock:
            events = core.end(time.monotonic())
            feedback = core.compute_feedback(force=True)
            rows = core.take_unstored()
            snapshot = core.snapshot()
            log_ = core.events.to_list()
        try:
            stored = self.storage.finish(session_id, rows, snapshot, log_)
        except Exception:  # kept for the next try (IdleSessions tries again)
            if rows is not None:
                with core.lock:
                    core.put_back_unstored(rows)
            raise
        if not stored:
            # Taken over while this instance was presumed gone: its end is not ours.
            self.owned.release([session_id])
            raise OwnedElsewhere(session_id, None)
        # Published once stored, so a rig never hears of an end that did not happen.
        self.transport.publish(session_id, "labels", events, core.seal_of("labels"))
        self.transport.publish(session_id, "feedback", feedback, core.seal_of("feedback"))
        self.owned.ended(session_id)
        if core.ros is not None:
            self.listen_ros()
        return core

    def idle_left(self, session_ids: list[str]) -> float:
        """Seconds until the first of these active sessions ends by itself, should no
        sample come (`IdleSessions.left`)."""
        return self.idle.left(session_ids)

    def _drop(self, session_id: str) -> None:
        self.labelling.forget(session_id)


def new_core(db: Session, row: LiveSession, sealed: bool = False,
             max_samples: int = MAX_SAMPLES) -> SessionCore:
    """The core of the session ``row``, its library read in transaction ``db``; its
    payloads sealed with the session's token when ``sealed``; holding at most
    ``max_samples`` samples. It starts now (`time.monotonic`) for its idle time.

    Raises
    ------
    LookupError
        The session's library is not stored.
    mdssb.InputError
        The labeller refuses the session's tooth frame.
    """
    prevalence = queries.library_prevalence(db, row.library_id)
    if prevalence is None:
        raise LookupError(f"no library with id {row.library_id!r}")
    model = library_models.model(row.library_id, lambda: _model_text(db, row.library_id))
    experts = prevalence.get("by_movement")
    if experts is None:  # a library stored before the table by movement: made from it
        experts = analysis.prevalence_by_movement(
            model.sample_labels_, queries.library_groups(db, row.library_id),
            [p.kind for p in model.primitives_])
    tooth = teeth.tooth(row.tooth)
    setup = SessionSetup(id=row.id, tooth=tooth.fdi, group=tooth.group,
                         tooth_name=tooth.name, lookahead_s=row.lookahead_s,
                         tooth_frame=row.tooth_frame,
                         token_digest=bytes.fromhex(row.token_hash) if sealed else None,
                         max_samples=max_samples, ros=row.ros or None)
    return SessionCore(setup, model, experts, now=time.monotonic())


def _model_text(db: Session, library_id: str) -> str:
    library = queries.get_library(db, library_id)
    if library is None:
        raise LookupError(f"no library with id {library_id!r}")
    return library.model
