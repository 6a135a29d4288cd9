"""Several service instances on one database (docs/operations.md, "Several instances").

Every `mdssb serve` process is an *instance*: a row of ``instances`` naming the URL the
other instances reach it at and the Zenoh endpoints its rigs connect to, heartbeated
every `HEARTBEAT_S`. An active live session is labelled by one instance, its owner
(``live_sessions.instance``):

- a request for a session that another live instance owns is forwarded to that
  instance (`service.api.forwarding`), so every instance answers for every session;
- an instance whose heartbeat is older than `LEASE_S`, or that left no row, is gone:
  the first instance that needs one of its sessions takes it over with one conditional
  UPDATE (`queries.take_over_session`) and rebuilds it from the stored samples
  (`OwnedSessions`);
- an instance that finds a session it labels owned by another (taken over while this
  one could not heartbeat) releases it.

Liveness compares each instance's own clock with the reader's, as the job lease does:
keep the clocks of the hosts synchronised (NTP).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Collection
from datetime import datetime, timedelta

from sqlalchemy.orm import Session

from service import clock
from service.live.core import SessionCore
from service.live.wire import ROW_WIDTH
from service.store import queries
from service.store.engine import SQLITE_BUSY_TIMEOUT_MS, transaction
from service.store.models import LiveSession, ServiceInstance
from service.store.states import SessionState

log = logging.getLogger("mdssb.instances")

#: An instance whose heartbeat is older than this is gone; its sessions can be taken.
LEASE_S = 10.0
HEARTBEAT_S = 2.0
#: The lease of an instance this process knows to run without asking the database (its
#: own labelling process, or the instance that started it): SQLite's busy timeout, the
#: longest a heartbeat waits for the write lock of a busy database without failing. A
#: late heartbeat of a running process is no reason to take its sessions, whose rigs
#: stream to it: their samples would be lost until they connected to the new owner.
SUPERVISED_LEASE_S = SQLITE_BUSY_TIMEOUT_MS / 1000
#: What `OwnedSessions.known` records for an active session another live instance owns.
ELSEWHERE = "elsewhere"
#: Ended sessions `OwnedSessions.known` remembers, the latest; an older one is read from
#: the database again when its id comes up, so a service running for months holds a
#: bounded set (a class day is a few thousand sessions).
KNOWN_ENDED = 20_000


def new_name() -> str:
    """A name no other process has: host, process id, and a random part (pids recur)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def is_alive(row: ServiceInstance | None, now: datetime | None = None,
             lease_s: float = LEASE_S) -> bool:
    """Whether ``row`` heartbeated within the lease."""
    return row is not None and row.heartbeat_at > (now or clock.now()) - timedelta(seconds=lease_s)


def live_owner(db, name: str | None, me: str,
               supervised: Collection[str] = ()) -> ServiceInstance | None:
    """The instance ``name`` if it is another one and alive, else None (no row, a stale
    heartbeat, or a session made before instances were recorded: ``name`` None).

    The instances named in ``supervised`` are known to run: their lease is
    `SUPERVISED_LEASE_S`."""
    if name is None or name == me:
        return None
    row = queries.get_instance(db, name)
    lease_s = SUPERVISED_LEASE_S if name in supervised else LEASE_S
    return row if is_alive(row, lease_s=lease_s) else None


def parent_of(name: str) -> str | None:
    """The instance that started the labelling process ``name`` (`LabellingProcesses`
    names its processes ``{instance}/{k}-{random}``), or None."""
    parent, slash, _ = name.rpartition("/")
    return parent if slash and parent else None


def live_instance_names(db) -> set[str]:
    return queries.live_instance_names(db, clock.now() - timedelta(seconds=LEASE_S))


def live_instances(db, names: list[str]) -> list[ServiceInstance]:
    """The rows of those of the instances ``names`` that are alive."""
    return queries.live_instances(db, names, clock.now() - timedelta(seconds=LEASE_S))


class OwnedElsewhere(Exception):
    """The session is labelled by another live instance, ``owner``.

    ``owner`` is None when the session changed hands while this instance worked on it;
    the request can then be sent again.
    """

    def __init__(self, session_id: str, owner: ServiceInstance | None):
        where = f"instance {owner.name}" if owner is not None else "another instance"
        super().__init__(f"session {session_id} is labelled by {where}")
        self.session_id, self.owner = session_id, owner


class Presence:
    """This process's row in ``instances``: added at start, heartbeated, deleted at stop.

    Parameters
    ----------
    sessions : sessionmaker
    name : str
        This instance's name (`new_name`).
    api_url : str
        Where the other instances reach this one (``Settings.api_url``).
    on_beat : callable, optional
        Called on the heartbeat thread after each heartbeat.
    """

    def __init__(self, sessions, name: str, api_url: str,
                 on_beat: Callable[[], None] | None = None):
        self.db, self.name, self.api_url, self.on_beat = sessions, name, api_url, on_beat
        self.endpoints: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, endpoints: list[str]) -> None:
        """Register, clearing the rows of instances that are gone, and start heartbeating."""
        self.endpoints = list(endpoints)
        now = clock.now()
        with transaction(self.db) as db:
            cleared = queries.clear_instances(db, self.api_url,
                                              now - timedelta(seconds=LEASE_S))
            queries.add_instance(db, self.name, self.api_url, self.endpoints, now)
        for row in cleared:
            if row.api_url == self.api_url and is_alive(row, now):
                # Either a killed process at this address, or the address is shared.
                log.warning("instance %s had heartbeated at %s, the advertise URL of this "
                            "one; if it still runs, give each instance its own "
                            "MDSSB_ADVERTISE_URL", row.name, self.api_url)
        self._thread = threading.Thread(target=self._run, name="mdssb-instance-heartbeat",
                                        daemon=True)
        self._thread.start()
        log.info("instance %s at %s, Zenoh %s", self.name, self.api_url, self.endpoints)

    def beat(self) -> None:
        with transaction(self.db) as db:
            # The row is locked first (SQLite's write lock, PostgreSQL's row lock) and the
            # time of the beat read after any wait for it: read before, a beat that waited
            # seconds for a busy database would store a heartbeat already seconds old.
            queries.lock_instance(db, self.name)
            if not queries.heartbeat_instance(db, self.name, clock.now()):
                # Cleared by an instance starting meanwhile: this heartbeat was late, or
                # that instance was given this one's advertise URL.
                log.warning("the row of instance %s (at %s) was gone; registering again",
                            self.name, self.api_url)
                queries.add_instance(db, self.name, self.api_url, self.endpoints, clock.now())
        if self.on_beat is not None:
            self.on_beat()

    def _run(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self.beat()
            except Exception:  # the database may be briefly away; the lease allows for it
                log.exception("instance heartbeat failed")

    def stop(self) -> None:
        """Stop heartbeating and delete the row: this instance's sessions can be taken
        over at once."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        with transaction(self.db) as db:
            queries.delete_instance(db, self.name)


class OwnedSessions:
    """The sessions this instance labels, and what it knows of the others.

    `live` holds the cores of the sessions this instance owns and labels; `known` maps
    every session id it has heard of to `SessionState.ACTIVE` (labelled here, or to be
    taken over when asked for), `ELSEWHERE` (another live instance owns it) or
    `SessionState.ENDED`. `lock` guards both; neither a session's lock nor the database
    is waited for while it is held (a request holding SQLite's write lock may wait for
    it). Rebuilding a session reads the database under `_loading` instead.

    Parameters
    ----------
    sessions : sessionmaker
    name : str
        This instance's name, the owner recorded with the sessions it labels.
    build : callable
        ``build(db, row)``: the `SessionCore` of a session row, read in transaction ``db``.
    on_drop : callable
        ``on_drop(session_id)``: called after this instance stops labelling a session.

    Attributes
    ----------
    supervised : callable
        ``supervised()``: the names of the instances this process knows to run (see
        `SUPERVISED_LEASE_S`); set by whoever knows.
    """

    def __init__(self, sessions, name: str,
                 build: Callable[[Session, LiveSession], SessionCore],
                 on_drop: Callable[[str], None]):
        self.db, self.name, self.build, self.on_drop = sessions, name, build, on_drop
        self.live: dict[str, SessionCore] = {}
        self.known: dict[str, str] = {}
        self.lock = threading.RLock()
        self._loading = threading.Lock()  # one rebuild or takeover at a time
        self._ended: deque[str] = deque()  # ids this instance ended, oldest first
        parent = parent_of(name)
        self.supervised: Callable[[], Collection[str]] = lambda: () if parent is None else (
            parent,)

    def owner(self, db: Session, name: str | None) -> ServiceInstance | None:
        """`live_owner` of a session recorded as labelled by ``name``, read in ``db``."""
        return live_owner(db, name, self.name, self.supervised())

    def load(self) -> None:
        """Learn the state of every stored session, and which are owned by live others."""
        with transaction(self.db, read_only=True) as db:
            alive = live_instance_names(db) - {self.name}
            self.known = {
                ident: ELSEWHERE if state == SessionState.ACTIVE and owner in alive else state
                for ident, state, owner in queries.live_session_states(db)}

    def token_hash(self, session_id: str) -> str | None:
        """The stored hash of the session's token (a repeated start replaces it)."""
        with transaction(self.db, read_only=True) as db:
            row = queries.get_live_session(db, session_id)
            return row.token_hash if row is not None else None

    def snapshot(self) -> dict[str, SessionCore]:
        """The sessions labelled here, as a dict of their own."""
        with self.lock:
            return dict(self.live)

    def __len__(self) -> int:
        with self.lock:
            return len(self.live)

    def register(self, session_id: str, core: SessionCore) -> None:
        """Start labelling a session whose row is committed."""
        with self.lock:
            self.live[session_id] = core
            self.known[session_id] = SessionState.ACTIVE

    def expect(self, session_id: str) -> None:
        """Take the samples of an active session this instance did not know of (and the
        session, if its owner is gone) when they come."""
        with self.lock:
            self.known.setdefault(session_id, SessionState.ACTIVE)

    def expect_elsewhere(self, session_id: str) -> None:
        """Know a session another instance started (a start placed on a labelling
        process): samples for it that come here are answered with where it is."""
        with self.lock:
            self.known.setdefault(session_id, ELSEWHERE)

    def get(self, session_id: str) -> SessionCore | None:
        """The core of an active session this instance owns, rebuilt from storage after a
        restart or when its owner is gone.

        Raises
        ------
        OwnedElsewhere
            Another live instance owns the session.
        """
        with self.lock:
            core = self.live.get(session_id)
            if core is not None:
                return core
            if self.known.get(session_id) == SessionState.ENDED:
                return None
        with self._loading:
            with self.lock:
                core = self.live.get(session_id)  # rebuilt while this call waited
            return core if core is not None else self._load(session_id)

    def ended(self, session_id: str) -> None:
        """Stop labelling a session that has ended."""
        with self.lock:
            self.known[session_id] = SessionState.ENDED
            self.live.pop(session_id, None)
            self._ended.append(session_id)
            while len(self._ended) > KNOWN_ENDED:
                forgotten = self._ended.popleft()
                if self.known.get(forgotten) == SessionState.ENDED:
                    del self.known[forgotten]
        self.on_drop(session_id)

    def mine(self, db: Session, ids: list[str], lock: bool = False) -> set[str]:
        """Those of ``ids`` this instance owns; ``lock`` holds their rows until ``db``
        ends (`queries.sessions_owned_by`)."""
        return queries.sessions_owned_by(db, ids, self.name, lock=lock)

    def release_lost(self) -> None:
        """Stop labelling the sessions another instance has taken over (while this one
        could not heartbeat, say)."""
        with self.lock:
            ids = list(self.live)
        if not ids:
            return
        with transaction(self.db, read_only=True) as db:
            mine = self.mine(db, ids)
        self.release([i for i in ids if i not in mine])

    def release(self, ids: list[str]) -> None:
        """Stop labelling sessions that another instance has taken over."""
        for session_id in ids:
            log.warning("session %s was taken over by another instance; no longer "
                        "labelled here", session_id)
            with self.lock:
                self.live.pop(session_id, None)
                self.known[session_id] = ELSEWHERE
            self.on_drop(session_id)

    def _load(self, session_id: str) -> SessionCore | None:
        """Rebuild an active session from the database: after a restart, or taken over
        from an instance that is gone."""
        if not self._own(session_id):
            return None
        # Read after the takeover: the rows the previous owner stored are all in.
        with transaction(self.db, read_only=True) as db:
            row = queries.get_live_session(db, session_id)
            rows = queries.live_session_rows(db, session_id, ROW_WIDTH)
            core = self.build(db, row)
            counts = dict(row.counts or {})
        core.restore(rows, counts, time.monotonic())
        with self.lock:
            self.live[session_id] = core
            self.known[session_id] = SessionState.ACTIVE
        log.info("session %s rebuilt from %d stored samples", session_id, len(rows))
        return core

    def _own(self, session_id: str) -> bool:
        """Whether the session is active and this instance owns it, taking it over from
        an owner that is gone.

        Raises
        ------
        OwnedElsewhere
            Another live instance owns the session.
        """
        for _ in range(2):  # once more after losing a takeover, to name the winner
            with transaction(self.db, read_only=True) as db:
                row = queries.get_live_session(db, session_id)
                if row is None or row.state != SessionState.ACTIVE:
                    if row is not None:
                        with self.lock:
                            self.known[session_id] = row.state
                    return False
                owner = self.owner(db, row.instance)
            if owner is not None:
                with self.lock:
                    self.known[session_id] = ELSEWHERE
                raise OwnedElsewhere(session_id, owner)
            if row.instance == self.name:
                return True
            with transaction(self.db) as db:
                if queries.take_over_session(db, session_id, row.instance, self.name):
                    log.info("session %s taken over from instance %s", session_id,
                             row.instance or "(none recorded)")
                    return True
        raise OwnedElsewhere(session_id, None)
