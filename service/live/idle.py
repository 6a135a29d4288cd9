"""Live sessions that end by themselves: no new sample for ``MDSSB_SESSION_IDLE_S``.

`IdleSessions.sweep` runs on the bridge's *store* thread after each storage pass (every
`storage.STORE_S`), off the labelling thread: ending a session labels its last windows
and writes to the database. It ends, through the same `LiveBridge.end` as
``POST /v1/sessions/{id}/end`` (rows, counts, event log, labels and feedback stored,
the last events and ``ended`` published once stored):

- a session this instance labels that took no new sample for ``idle_s``
  (`SessionCore.is_idle`: since its start, its last new sample or its rebuild);
- an active session that no live instance labels (its instance stopped or is gone,
  and nothing asked for it since), once this instance has seen it so for ``idle_s``:
  it takes the session over, rebuilds it from its stored samples and ends it. Several
  instances may try; the takeover lets one of them.

The time of a session's last sample is not stored, so a restart or a takeover starts
its idle time again: a session whose rig never comes back ends ``idle_s`` after it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from datetime import timedelta

from service import clock
from service.live.core import SessionCore
from service.live.ownership import LEASE_S, OwnedElsewhere, OwnedSessions
from service.store import queries
from service.store.engine import transaction
from service.store.states import SessionState

log = logging.getLogger("mdssb.live")

#: Sessions no live instance labels ended per sweep at most: each is rebuilt from all its
#: stored samples first, and the store thread must get back to storing.
ORPHANS_PER_SWEEP = 4


class IdleSessions:
    """End the sessions that are idle.

    Parameters
    ----------
    sessions : sessionmaker
    owned : OwnedSessions
    idle_s : float
        ``Settings.session_idle_s``.
    end : callable
        ``end(session_id)``: `LiveBridge.end`, returning None when there was nothing to
        end, raising `OwnedElsewhere` when another instance labels the session.
    """

    def __init__(self, sessions, owned: OwnedSessions, idle_s: float,
                 end: Callable[[str], SessionCore | None]):
        self.db, self.owned, self.idle_s, self.end = sessions, owned, idle_s, end
        #: Active sessions no live instance labels: when this instance first saw each so.
        self._orphaned: dict[str, float] = {}
        #: Sessions whose end failed: when to try again.
        self._retry_at: dict[str, float] = {}

    def sweep(self, now: float | None = None) -> list[str]:
        """End every idle session; the ids of those ended."""
        now = time.monotonic() if now is None else now
        due = []
        for session_id, core in self.owned.snapshot().items():
            with core.lock:
                # An ended core still labelled here: its end was not stored (the
                # database was away), so it is stored again; an end being stored at
                # this moment is waited for (`LiveBridge.end`), and this one finds it
                # ended.
                if core.is_idle(now, self.idle_s) or core.state != SessionState.ACTIVE:
                    due.append(session_id)
        due += self._orphans(now)
        return [session_id for session_id in due
                if now >= self._retry_at.get(session_id, now) and self._end(session_id, now)]

    def left(self, session_ids: list[str], now: float | None = None) -> float:
        """Seconds until the first of ``session_ids`` ends by itself if no sample comes;
        ``idle_s`` for a session another instance labels (at most that)."""
        now = time.monotonic() if now is None else now
        live, orphaned = self.owned.snapshot(), dict(self._orphaned)
        left = [self.idle_s]
        for session_id in session_ids:
            core = live.get(session_id)
            if core is not None:
                with core.lock:
                    left.append(core.idle_left(now, self.idle_s))
            elif session_id in orphaned:
                left.append(orphaned[session_id] + self.idle_s - now)
        return max(min(left), 0.0)

    def _orphans(self, now: float) -> list[str]:
        """The sessions no live instance has labelled for ``idle_s`` as seen here."""
        with transaction(self.db, read_only=True) as db:
            ids = queries.orphaned_live_sessions(db, clock.now() - timedelta(seconds=LEASE_S))
        live = self.owned.snapshot()
        self._orphaned = {i: self._orphaned.get(i, now) for i in ids if i not in live}
        due = [i for i, since in self._orphaned.items() if now - since >= self.idle_s]
        return due[:ORPHANS_PER_SWEEP]

    def _end(self, session_id: str, now: float) -> bool:
        self._orphaned.pop(session_id, None)
        try:
            ended = self.end(session_id) is not None
        except OwnedElsewhere:  # another instance took it over first, or labels it
            return False
        except Exception:  # the database is away, say: tried again idle_s later
            log.exception("session %s could not be ended after %g s idle", session_id,
                          self.idle_s)
            self._retry_at[session_id] = now + self.idle_s
            return False
        self._retry_at.pop(session_id, None)
        if ended:
            log.info("session %s ended after %g s without a new sample", session_id,
                     self.idle_s)
        return ended
