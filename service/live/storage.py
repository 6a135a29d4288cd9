"""Storing live sessions: the samples received and the counts, every second, and the end.

`Storage.store` writes the rows every session received since the last pass, with its
counts and ``last_seq``, so a rig that reconnects after a restart resends from
``last_seq``. Only what this instance still owns is written, with the rows held until
commit (`OwnedSessions.mine`): a session is never stored by two instances. Rows whose
write failed are put back and go with the next pass.
"""

from __future__ import annotations

import logging
import threading
import zlib
from collections.abc import Callable

import numpy as np

from service import clock
from service.live.ownership import OwnedSessions
from service.live.timing import Busy
from service.store import queries
from service.store.engine import transaction

log = logging.getLogger("mdssb.live")

STORE_S = 1.0
#: Each pass of the store thread stores one of these slices of the sessions (by a hash
#: of the id), so each session is stored once every `STORE_S`. All 250 sessions of a
#: labelling process at once took 100-300 ms of wall time, and the process's labelling
#: passes took three times as long while it ran: the store thread's CPU competes for
#: the same cores. A fifth at a time spreads that over the second.
STORE_SLICES = 5


class Storage:
    """The database side of the live sessions an instance labels.

    Parameters
    ----------
    sessions : sessionmaker
    owned : OwnedSessions
    busy : Busy
        Where the time spent storing is added up (``store_s``).
    """

    def __init__(self, sessions, owned: OwnedSessions, busy: Busy):
        self.db, self.owned, self.busy = sessions, owned, busy

    def run(self, stop: threading.Event, then: Callable[[], object] | None = None) -> None:
        """Store every session once every `STORE_S`, a slice at a time, until ``stop``
        is set (the store thread), calling ``then`` after each round
        (`IdleSessions.sweep`)."""
        part = 0
        while not stop.wait(STORE_S / STORE_SLICES):
            try:
                self.store((part, STORE_SLICES))
            except Exception:  # the database may be briefly away; rows are kept
                log.exception("storing live samples failed")
            part = (part + 1) % STORE_SLICES
            if then is not None and part == 0:
                try:
                    then()
                except Exception:
                    log.exception("the pass after storing live samples failed")

    def store(self, part: tuple[int, int] | None = None) -> None:
        """Write the sessions' new rows and counts in one transaction: every session's,
        or those of slice ``k`` of ``n`` for ``part=(k, n)``."""
        with self.busy.timed("store_s"):
            self._store(part)

    def _store(self, part: tuple[int, int] | None) -> None:
        taken = []
        for session_id, core in self.owned.snapshot().items():
            if part is not None and zlib.crc32(session_id.encode()) % part[1] != part[0]:
                continue
            with core.lock:
                rows = core.take_unstored()
                if rows is None:
                    continue
                taken.append((session_id, core, rows, dict(core.counts), core.last_seq))
        if not taken:
            return
        try:
            with transaction(self.db) as db:
                mine = self.owned.mine(db, [t[0] for t in taken], lock=True)
                lost = [t[0] for t in taken if t[0] not in mine]
                kept = [t for t in taken if t[0] in mine]
                # One INSERT and one UPDATE for all sessions, not two statements a
                # session: this runs every second for every session.
                queries.add_live_session_chunks(
                    db, [(ident, rows) for ident, _, rows, _, _ in kept])
                queries.update_live_session_progress(
                    db, [(ident, counts, last_seq) for ident, _, _, counts, last_seq in kept])
        except Exception:
            for _, core, rows, _, _ in taken:
                with core.lock:
                    core.put_back_unstored(rows)
            raise
        # Their new owner has what was stored; the rigs resend the rest to it.
        self.owned.release(lost)

    def finish(self, session_id: str, rows: np.ndarray | None, snapshot: dict,
               events: list[dict]) -> bool:
        """Store the end of a session: its last rows, counts, event log, labels and
        feedback (``snapshot`` as `SessionCore.snapshot` gives it), state ended.

        Returns
        -------
        bool
            False, with nothing written, when this instance does not own the session.
        """
        with transaction(self.db) as db:
            if not self.owned.mine(db, [session_id], lock=True):
                return False
            if rows is not None:
                queries.add_live_session_chunks(db, [(session_id, rows)])
            queries.end_live_session(
                db, session_id, ended_at=clock.now(), last_seq=snapshot["last_seq"],
                counts=snapshot["counts"], events=events,
                summary={"labels": snapshot["labels"], "feedback": snapshot["feedback"]})
        return True
