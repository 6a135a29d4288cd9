"""Several service instances on one database (docs/operations.md, "Several instances").

Every `mdssb serve` process is an *instance*: a row of ``instances`` naming the URL the
other instances reach it at and the Zenoh endpoints its rigs connect to, heartbeated
every `HEARTBEAT_S`. An active live session is labelled by one instance, its owner
(``live_sessions.instance``):

- a request for a session that another live instance owns is forwarded to that
  instance (`service.api.forwarding`), so every instance answers for every session;
- an instance whose heartbeat is older than `LEASE_S`, or that left no row, is gone:
  the first instance that needs one of its sessions takes it over with one conditional
  UPDATE (`queries.take_over_session`) and rebuilds it from the stored samples.

Liveness compares each instance's own clock with the reader's, as the job lease does:
keep the clocks of the hosts synchronised (NTP).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import uuid
from collections.abc import Callable
from datetime import datetime, timedelta

from service import clock
from service.store import queries
from service.store.engine import transaction
from service.store.models import Instance

log = logging.getLogger("mdssb.instances")

#: An instance whose heartbeat is older than this is gone; its sessions can be taken.
LEASE_S = 10.0
HEARTBEAT_S = 2.0


def new_name() -> str:
    """A name no other process has: host, process id, and a random part (pids recur)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def is_alive(row: Instance | None, now: datetime | None = None) -> bool:
    """Whether ``row`` heartbeated within the lease."""
    return row is not None and row.heartbeat_at > (now or clock.now()) - timedelta(seconds=LEASE_S)


def live_owner(db, name: str | None, me: str) -> Instance | None:
    """The instance ``name`` if it is another one and alive, else None (no row, a stale
    heartbeat, or a session made before instances were recorded: ``name`` None)."""
    if name is None or name == me:
        return None
    row = queries.get_instance(db, name)
    return row if is_alive(row) else None


def live_instance_names(db) -> set[str]:
    return queries.live_instance_names(db, clock.now() - timedelta(seconds=LEASE_S))


class OwnedElsewhere(Exception):
    """The session is labelled by another live instance, ``owner``.

    ``owner`` is None when the session changed hands while this instance worked on it;
    the request can then be sent again.
    """

    def __init__(self, session_id: str, owner: Instance | None):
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
