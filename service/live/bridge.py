"""The live bridge: the service's one Zenoh session and the threads behind it (SPEC 5).

Three threads, none of them Zenoh's own:

- *drain* blocks on the subscriber's bounded FIFO channel and moves every message to
  an unbounded in-process queue at once, so Zenoh's channel never fills and drops;
- *work* takes what the queue holds every few milliseconds, decodes it, hands rows
  to each session's `LiveSession` and publishes the events and feedback;
- *store* writes the rows received since its last pass, and the counts, every
  second, so a rig that reconnects after a restart resends from ``last_seq``.

The bridge labels the sessions this instance owns (`service.instances`): the ones
started here and the ones it took over from an instance that is gone. Its
`Presence` heartbeats on a thread of its own.

Zenoh is only called from these threads and from request handlers, never from a
Zenoh callback. Job processes are spawned, so they never inherit this session.
"""

from __future__ import annotations

import json
import logging
import queue
import socket
import threading
import time
from collections import defaultdict
from contextlib import contextmanager

import numpy as np
import zenoh
from sqlalchemy import insert, update

from mdssb import MDSSB, teeth
from mdssb.stream import StreamingLabeller
from service import clock
from service.live import ownership
from service.live.core import LiveSession, SessionSetup
from service.live.ownership import OwnedElsewhere, Presence
from service.live.wire import (
    SAMPLES_KEYS,
    all_usable,
    decode,
    encode_rows,
    session_key,
    session_of,
)
from service.store import queries
from service.store.engine import transaction
from service.store.models import LiveSession as SessionRow
from service.store.models import LiveSessionChunk

log = logging.getLogger("mdssb.live")

#: Slots of the subscriber's channel; the drain thread empties it continuously.
CHANNEL_CAPACITY = 65_536
_TICK_S = 0.01
_STORE_S = 1.0
_FEEDBACK_S = 0.5
_FEEDBACK_AT_LEAST_S = 1.0
_FEEDBACK_PASS_S = 0.1
#: Messages taken per tick at most, so one flood cannot starve publishing.
_TICK_MESSAGES = 20_000
#: One "ended"/unknown notice per session id and second at most.
_NOTICE_S = 1.0


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on at the moment (for port 0 in endpoints, and tests)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def resolve_endpoints(endpoints: str) -> list[str]:
    """The listen endpoints, with a port of 0 replaced by a free port.

    Zenoh itself would listen on an ephemeral port but does not tell which, and a
    rig has to know where to connect.
    """
    out = []
    for endpoint in filter(None, (e.strip() for e in endpoints.split(","))):
        protocol, _, address = endpoint.partition("/")
        host, _, port = address.rpartition(":")
        if protocol in ("tcp", "udp") and port == "0":
            endpoint = f"{protocol}/{host}:{free_port(host.strip('[]'))}"
        out.append(endpoint)
    return out


def zenoh_config(mode: str, listen: list[str], connect: list[str],
                 multicast: bool = False) -> zenoh.Config:
    """A Zenoh configuration from the service's settings."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    return config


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
        self.name = ownership.new_name()
        self.presence = Presence(sessions, self.name, settings.api_url,
                                 on_beat=self._release_lost)
        self.endpoints: list[str] = []
        self.stats = {"messages": 0, "samples": 0, "unknown_session_messages": 0,
                      "ended_session_messages": 0, "unreadable_messages": 0,
                      "other_instance_messages": 0}
        #: Seconds spent per stage since start, to say where the time goes.
        self.busy = {"decode_s": 0.0, "label_s": 0.0, "publish_s": 0.0, "feedback_s": 0.0,
                     "store_s": 0.0}
        #: Longest wait of a message between arrival and labelling (reset when read).
        self.lag_s = 0.0
        self._live: dict[str, LiveSession] = {}
        # Session id -> "active" (labelled here, or to be taken over when its samples
        # come), "elsewhere" (another live instance owns it) or "ended".
        self._known: dict[str, str] = {}
        self._models: dict[str, tuple[MDSSB, dict]] = {}
        self._lock = threading.RLock()  # guards the three dicts above
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._last_notice: dict[str, float] = {}
        self._last_owner_check: dict[str, float] = {}
        self._last_feedback: dict[str, float] = {}
        self._next_feedback_pass = 0.0
        self._session: zenoh.Session | None = None

    # -- life cycle ---------------------------------------------------------------------

    def start(self) -> None:
        s = self.settings
        self.endpoints = resolve_endpoints(s.zenoh_listen)
        connect = [e.strip() for e in s.zenoh_connect.split(",") if e.strip()]
        try:
            self._session = zenoh.open(zenoh_config(s.zenoh_mode, self.endpoints, connect,
                                                    s.zenoh_multicast))
        except zenoh.ZError as e:
            raise RuntimeError(f"MDSSB_ZENOH_LISTEN / MDSSB_ZENOH_CONNECT: the Zenoh session "
                               f"could not open ({e})") from None
        # Registered before the subscriber exists: a session taken over because its
        # samples came must not belong to an instance without a row.
        self.presence.start(self.endpoints)
        with transaction(self.db, read_only=True) as db:
            alive = ownership.live_instance_names(db) - {self.name}
            self._known = {
                ident: "elsewhere" if state == "active" and owner in alive else state
                for ident, state, owner in queries.live_session_states(db)}
        self._subscriber = self._session.declare_subscriber(
            SAMPLES_KEYS, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY))
        for name, target in (("drain", self._drain), ("work", self._work),
                             ("store", self._store_loop)):
            thread = threading.Thread(target=target, name=f"mdssb-live-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("zenoh %s session listening on %s", s.zenoh_mode, self.endpoints or "nothing")

    def stop(self) -> None:
        """Store what is pending and close the Zenoh session (an open one hangs exit)."""
        self._stop.set()
        for thread in self._threads[1:]:
            thread.join(timeout=10)
        try:
            self.store()
        finally:
            try:
                # After the last store: whoever takes a session over finds every row.
                self.presence.stop()
            except Exception:  # the row goes stale instead; the lease ends it
                log.exception("could not delete the row of instance %s", self.name)
            if self._session is not None:
                self._session.close()  # ends the drain thread's recv
            if self._threads:
                self._threads[0].join(timeout=5)
            self._threads = []

    def take_lag(self) -> float:
        """The longest message wait since the last call (see `lag_s`)."""
        lag, self.lag_s = self.lag_s, 0.0
        return lag

    @property
    def active_count(self) -> int:
        with self._lock:
            return len(self._live)

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._session.is_closed()

    # -- sessions, for the REST routes ----------------------------------------------------

    def prepare(self, row: SessionRow) -> LiveSession:
        """The live state of a new session (raises ValueError for a bad tooth frame)."""
        return self._new_live(row)

    def register(self, session_id: str, live: LiveSession) -> None:
        """Start labelling a session whose row is committed."""
        with self._lock:
            self._live[session_id] = live
            self._known[session_id] = "active"

    def expect(self, session_id: str) -> None:
        """Take the samples of an active session this bridge did not know of (and the
        session, if its owner is gone) when they come."""
        with self._lock:
            self._known.setdefault(session_id, "active")

    def get(self, session_id: str) -> LiveSession | None:
        """The live state of an active session this instance owns, rebuilt from storage
        after a restart or when its owner is gone.

        Raises
        ------
        OwnedElsewhere
            Another live instance owns the session.
        """
        with self._lock:
            live = self._live.get(session_id)
            if live is not None:
                return live
            if self._known.get(session_id) == "ended":
                return None
            return self._load(session_id)

    def end(self, session_id: str) -> LiveSession | None:
        """Label to the end, publish the last events, store everything and the summary."""
        live = self.get(session_id)
        if live is None:
            return None
        with live.lock:
            events = live.end(time.monotonic())
            feedback = live.compute_feedback(force=True)
            rows = live.take_unstored()
            snapshot = live.snapshot()
            log_ = list(live.events)
        with transaction(self.db) as db:
            lost = not queries.sessions_owned_by(db, [session_id], self.name, lock=True)
            if not lost:
                if rows is not None:
                    db.execute(insert(LiveSessionChunk), [_chunk_fields(session_id, rows)])
                db.execute(update(SessionRow).where(SessionRow.id == session_id).values(
                    state="ended", ended_at=clock.now(), last_seq=snapshot["last_seq"],
                    counts=snapshot["counts"], events=log_,
                    summary={"labels": snapshot["labels"], "feedback": snapshot["feedback"]}))
        if lost:  # taken over while this instance was presumed gone: its end is not ours
            self._release([session_id])
            raise OwnedElsewhere(session_id, None)
        # Published once stored, so a rig never hears of an end that did not happen.
        self._publish(session_id, "labels", events)
        self._publish(session_id, "feedback", feedback)
        with self._lock:
            self._known[session_id] = "ended"
            self._live.pop(session_id, None)
        self._last_feedback.pop(session_id, None)
        return live

    def _model(self, library_id: str) -> tuple[MDSSB, dict]:
        with self._lock:
            cached = self._models.get(library_id)
        if cached is None:
            with transaction(self.db, read_only=True) as db:
                library = queries.get_library(db, library_id)
                if library is None:
                    raise LookupError(f"no library with id {library_id!r}")
                cached = (MDSSB.from_dict(json.loads(library.model)), library.prevalence)
            with self._lock:
                self._models[library_id] = cached
        return cached

    def _new_live(self, row: SessionRow) -> LiveSession:
        model, prevalence = self._model(row.library_id)
        tooth = teeth.tooth(row.tooth)
        setup = SessionSetup(id=row.id, tooth=tooth.fdi, group=tooth.group,
                             tooth_name=tooth.name, lookahead_s=row.lookahead_s,
                             tooth_frame=row.tooth_frame)
        return LiveSession(setup, model, prevalence)

    def _load(self, session_id: str) -> LiveSession | None:
        """Rebuild an active session from the database: after a restart, or taken over
        from an instance that is gone."""
        for _ in range(2):  # once more after losing a takeover, to name the winner
            with transaction(self.db, read_only=True) as db:
                row = db.get(SessionRow, session_id)
                if row is None or row.state != "active":
                    if row is not None:
                        self._known[session_id] = row.state
                    return None
                owner = ownership.live_owner(db, row.instance, self.name)
            if owner is not None:
                self._known[session_id] = "elsewhere"
                raise OwnedElsewhere(session_id, owner)
            if row.instance == self.name:
                break
            with transaction(self.db) as db:
                if queries.take_over_session(db, session_id, row.instance, self.name):
                    log.info("session %s taken over from instance %s", session_id,
                             row.instance or "(none recorded)")
                    break
        else:
            raise OwnedElsewhere(session_id, None)
        # Read after the takeover: the rows the previous owner stored are all in.
        with transaction(self.db, read_only=True) as db:
            row = db.get(SessionRow, session_id)
            rows = queries.live_session_rows(db, session_id)
            live = self._new_live(row)
            counts = dict(row.counts or {})
        live.restore(rows, counts, time.monotonic())
        self._live[session_id] = live
        self._known[session_id] = "active"
        log.info("session %s rebuilt from %d stored samples", session_id, len(rows))
        return live

    def _release_lost(self) -> None:
        """Stop labelling the sessions another instance has taken over (while this one
        could not heartbeat, say)."""
        with self._lock:
            ids = list(self._live)
        if not ids:
            return
        with transaction(self.db, read_only=True) as db:
            mine = queries.sessions_owned_by(db, ids, self.name)
        self._release([i for i in ids if i not in mine])

    def _release(self, ids: list[str]) -> None:
        for session_id in ids:
            log.warning("session %s was taken over by another instance; no longer "
                        "labelled here", session_id)
            with self._lock:
                self._live.pop(session_id, None)
                self._known[session_id] = "elsewhere"
            self._last_feedback.pop(session_id, None)

    # -- threads --------------------------------------------------------------------------

    def _drain(self) -> None:
        while True:
            try:
                sample = self._subscriber.recv()
            except zenoh.ZError:  # the session closed
                return
            self._inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def _work(self) -> None:
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                self.tick()
            except Exception:  # a bug must not end live labelling for every session
                log.exception("live tick failed")
            # At most one pass per tick: under load a pass takes what a whole tick
            # brought, so the fixed costs of a pass and of labelling are shared.
            rest = _TICK_S - (time.monotonic() - started)
            if rest > 0:
                self._stop.wait(rest)

    def tick(self, timeout: float = _TICK_S) -> None:
        """Deliver what arrived, advance every session, publish events and feedback."""
        messages = self._collect(timeout)
        now = time.monotonic()
        if messages:
            self.lag_s = max(self.lag_s, now - messages[0][2])
        by_session: dict[str, list[bytes]] = defaultdict(list)
        for key, payload, _ in messages:
            by_session[session_of(key) or ""].append(payload)
        self.stats["messages"] += len(messages)
        with self._lock:
            sessions = dict(self._live)
        delivered = []
        for session_id, payloads in by_session.items():
            live = sessions.get(session_id) or self._lookup(session_id, len(payloads))
            if live is None:
                continue
            sessions[session_id] = live
            with self._timed("decode_s"):
                delivered.append((live, self._decode(live, payloads)))
        with self._timed("decode_s"):
            self._deliver(delivered, now)
        events: dict[str, list[dict]] = {}
        due: list[tuple[str, LiveSession]] = []
        with self._timed("label_s"):
            for session_id, live in sessions.items():
                if session_id in by_session or live.has_waiting:
                    with live.lock:
                        if live.state != "active":
                            continue
                        events[session_id] = live.advance(now, label=False)
                        if live.label_due:
                            due.append((session_id, live))
            self._label(due, events)
        for session_id, batch in events.items():
            self._publish(session_id, "labels", batch)
        if now >= self._next_feedback_pass:  # a look at every session ten times a second
            self._next_feedback_pass = now + _FEEDBACK_PASS_S
            for session_id, live in sessions.items():
                self._maybe_feedback(session_id, live, now)

    @staticmethod
    def _label(due: list[tuple[str, LiveSession]], events: dict[str, list[dict]]) -> None:
        """Label every ready session in one batch (see StreamingLabeller.label_many)."""
        locks = [live.lock for _, live in due]
        for lock in locks:  # only this thread ever holds more than one session lock
            lock.acquire()
        try:
            labelled = StreamingLabeller.label_many([live.labeller for _, live in due])
            for (session_id, live), batch in zip(due, labelled, strict=True):
                events[session_id] = events.get(session_id, []) + live.record_labels(batch)
        finally:
            for lock in locks:
                lock.release()

    def _collect(self, timeout: float) -> list[tuple[str, bytes, float]]:
        try:
            messages = [self._inbox.get(timeout=timeout)]
        except queue.Empty:
            return []
        while len(messages) < _TICK_MESSAGES:
            try:
                messages.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        return messages

    def _lookup(self, session_id: str, n_messages: int) -> LiveSession | None:
        state = self._known.get(session_id)
        now = time.monotonic()
        if state == "elsewhere":
            # Its samples came here: its owner may be gone. Asked once a second at most.
            if now - self._last_owner_check.get(session_id, -np.inf) < _NOTICE_S:
                self.stats["other_instance_messages"] += n_messages
                return None
            self._last_owner_check[session_id] = now
        if state in ("active", "elsewhere"):
            try:
                return self.get(session_id)
            except OwnedElsewhere:
                self.stats["other_instance_messages"] += n_messages
                return None
            except Exception:
                log.exception("session %s could not be rebuilt", session_id)
                return None
        if state is None:
            # Not a session of this service: no answer, or a flood would be amplified.
            self.stats["unknown_session_messages"] += n_messages
            return None
        self.stats["ended_session_messages"] += n_messages
        if now - self._last_notice.get(session_id, -np.inf) >= _NOTICE_S:
            self._last_notice[session_id] = now
            self._publish(session_id, "labels", [{
                "type": "rejected", "count": n_messages,
                "reasons": ["the session has ended"]}])
        return None

    def _decode(self, live: LiveSession, payloads: list[bytes]) -> np.ndarray:
        """The readable rows of one session's messages; the unreadable ones refused."""
        readable = []
        for payload in payloads:
            decoded = decode(payload)
            if decoded.problems:
                if not len(decoded.rows):
                    self.stats["unreadable_messages"] += 1
                with live.lock:
                    live.refuse(decoded.refused, decoded.problems)
            readable.append(decoded.rows)
        return np.concatenate(readable)

    def _deliver(self, delivered: list[tuple[LiveSession, np.ndarray]], now: float) -> None:
        if not delivered:
            return
        # Good traffic is the rule: one test over every session's rows of this tick
        # instead of one per message; rows are checked one by one only when it fails.
        usable = all_usable(np.concatenate([rows for _, rows in delivered]))
        for live, rows in delivered:
            self.stats["samples"] += len(rows)
            with live.lock:
                live.receive(rows, now, usable=usable)  # the messages of a tick as one batch

    def _maybe_feedback(self, session_id: str, live: LiveSession, now: float) -> None:
        last = self._last_feedback.get(session_id, -np.inf)
        if now - last < _FEEDBACK_S or live.state != "active":
            return
        with self._timed("feedback_s"), live.lock:
            feedback = live.compute_feedback(force=now - last >= _FEEDBACK_AT_LEAST_S)
        if feedback is not None:
            self._last_feedback[session_id] = now
            self._publish(session_id, "feedback", feedback)

    def _publish(self, session_id: str, what: str, payload) -> None:
        if not payload or self._session is None:
            return
        try:
            with self._timed("publish_s"):
                self._session.put(session_key(session_id, what), json.dumps(payload),
                                  encoding=zenoh.Encoding.APPLICATION_JSON,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        except zenoh.ZError:
            log.warning("could not publish %s of session %s", what, session_id)

    @contextmanager
    def _timed(self, stage: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.busy[stage] += time.perf_counter() - start

    # -- storage --------------------------------------------------------------------------

    def _store_loop(self) -> None:
        while not self._stop.wait(_STORE_S):
            try:
                self.store()
            except Exception:  # the database may be briefly away; rows are kept
                log.exception("storing live samples failed")

    def store(self) -> None:
        """Write every session's new rows and counts in one transaction."""
        with self._timed("store_s"):
            self._store()

    def _store(self) -> None:
        with self._lock:
            sessions = dict(self._live)
        taken = []
        for session_id, live in sessions.items():
            with live.lock:
                rows = live.take_unstored()
                if rows is None:
                    continue
                taken.append((session_id, live, rows, dict(live.counts), live.last_seq))
        if not taken:
            return
        try:
            with transaction(self.db) as db:
                # Only what this instance still owns, with the rows held until commit:
                # a session is never stored by two instances.
                mine = queries.sessions_owned_by(db, [t[0] for t in taken], self.name,
                                                 lock=True)
                lost = [t[0] for t in taken if t[0] not in mine]
                kept = [t for t in taken if t[0] in mine]
                if kept:
                    # One INSERT and one UPDATE for all sessions (executemany), not two
                    # statements a session: this runs twice a second for every session.
                    db.execute(insert(LiveSessionChunk),
                               [_chunk_fields(ident, rows) for ident, _, rows, _, _ in kept])
                    db.execute(update(SessionRow), [
                        {"id": ident, "counts": counts, "last_seq": last_seq}
                        for ident, _, _, counts, last_seq in kept])
        except Exception:
            for _, live, rows, _, _ in taken:
                with live.lock:
                    live.put_back_unstored(rows)
            raise
        # Their new owner has what was stored; the rigs resend the rest to it.
        self._release(lost)


def _chunk_fields(session_id: str, rows: np.ndarray) -> dict:
    seq = rows[:, 0]
    return {"session_id": session_id, "first_seq": int(seq.min()), "last_seq": int(seq.max()),
            "n_rows": len(rows), "rows": encode_rows(rows)}
