"""The labelling loop: samples in, labels and feedback out, every few milliseconds.

Each tick of `LabellingLoop` takes what the transport's inbox holds, groups it by
session (`wire.session_of`, or the ROS 2 keys a session named: ``ros_routes``),
decodes it (sample rows, or a ROS-fed session's pose and wrench through its
`RosFeed`), hands each session's rows to its `SessionCore` as one batch, advances
every session that got rows or waits for some, labels every window that became ready
in one batch (`StreamingLabeller.label_many`), and publishes the events; ten times a
second it looks whether a session's feedback is due (docs/live.md: at least once a
second, at most twice), a tenth of the sessions every 10 ms.

It runs on the bridge's *work* thread, the only thread that ever holds more than one
session's lock. `catch_up` lets another thread wait until everything that arrived before
it has been handed to the sessions (an end takes in every sample that came before it),
and `load` says how busy the loop is, which the admission of new sessions reads
(`LiveBridge.admit`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from itertools import islice

import numpy as np

from mdssb.stream import StreamingLabeller
from service.live.core import SessionCore
from service.live.ownership import ELSEWHERE, OwnedElsewhere, OwnedSessions
from service.live.sealing import Seal, SealError, WrongKey
from service.live.timing import Busy, Load
from service.live.wire import ROW_WIDTH, all_usable, decode, session_of
from service.store.states import SessionState

log = logging.getLogger("mdssb.live")

TICK_S = 0.01
_FEEDBACK_S = 0.5
_FEEDBACK_AT_LEAST_S = 1.0
_FEEDBACK_PASS_S = 0.1
#: Each feedback pass looks at one of these slices of the sessions, a slice every
#: `_FEEDBACK_PASS_S` / `_FEEDBACK_SLICES`: all of them at once made every tenth
#: labelling pass half as long again.
_FEEDBACK_SLICES = 10
#: Messages taken per tick at most, so one flood cannot starve publishing.
_TICK_MESSAGES = 20_000
#: One "ended"/unknown notice per session id and second at most.
_NOTICE_S = 1.0
#: The key of a `catch_up` mark in the inbox: no Zenoh key is empty.
_MARK = ""


class LabellingLoop:
    """Label the sessions this instance owns as their samples come.

    Parameters
    ----------
    inbox : queue.SimpleQueue
        ``(key, payload, arrival time.monotonic())`` of every message (`Transport.inbox`).
    owned : OwnedSessions
        The sessions to label.
    publish : callable
        ``publish(session_id, channel, payload, seal)`` (`Transport.publish`).
    busy : Busy
        Where the time of decoding, labelling and feedback is added up.
    sealed : bool
        Whether payloads are sealed (`service.live.sealing`): then a message for an
        ended session gets no answer, as there is no key left to seal one with.
    ros_routes : dict, optional
        ``key -> (session id, "pose" or "wrench")`` of the ROS 2 keys sessions take their
        samples from; replaced whole, never changed in place, by its owner.
    alone : bool
        Whether this instance's Zenoh network is its own (a router connected to nothing):
        then samples for a session another instance labels came from a rig that
        connected here by mistake, and it is told where to go. On a shared network every
        instance sees every sample, and they are only counted.
    clock : callable
        The clock of the messages' arrival times, which paces feedback and notices (a
        benchmark or a test runs the loop on a simulated one).
    """

    def __init__(self, inbox: queue.SimpleQueue, owned: OwnedSessions,
                 publish: Callable[[str, str, object, Seal | None], None], busy: Busy,
                 sealed: bool = False, ros_routes: dict | None = None, alone: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        self.inbox, self.owned, self.publish, self.busy = inbox, owned, publish, busy
        self.clock = clock
        self.sealed, self.alone = sealed, alone
        self.ros_routes: dict[str, tuple[str, str]] = ros_routes or {}
        self.stats = {"messages": 0, "samples": 0, "unknown_session_messages": 0,
                      "ended_session_messages": 0, "unreadable_messages": 0,
                      "other_instance_messages": 0, "unsealed_messages": 0,
                      "ros_messages": 0}
        #: Longest wait of a message between arrival and labelling (reset when read).
        self.lag_s = 0.0
        self._last_notice: dict[str, float] = {}
        self._last_owner_check: dict[str, float] = {}
        self._last_token_check: dict[str, float] = {}
        self._last_feedback: dict[str, float] = {}
        self._next_feedback_pass = 0.0
        self._feedback_slice = 0
        #: How busy the loop is and how long messages wait for it.
        self.load = Load()
        self._running = threading.Event()

    def run(self, stop: threading.Event) -> None:
        """Tick until ``stop`` is set (the work thread)."""
        self._running.set()
        try:
            self._run(stop)
        finally:
            self._running.clear()
            self._release_marks()

    def _run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            started = time.monotonic()
            try:
                self.tick()
            except Exception:  # a bug must not end live labelling for every session
                log.exception("live tick failed")
            # At most one pass per tick: under load a pass takes what a whole tick
            # brought, so the fixed costs of a pass and of labelling are shared.
            rest = TICK_S - (time.monotonic() - started)
            if rest > 0:
                stop.wait(rest)

    def catch_up(self, timeout: float) -> bool:
        """Wait until every message that arrived before this call has been handed to its
        session (received, decoded and advanced); False if that took over ``timeout``
        seconds or the loop is not running."""
        if not self._running.is_set():
            return False
        done = threading.Event()
        self.inbox.put((_MARK, done, self.clock()))
        return done.wait(timeout)  # a mark left as the loop stops is set on its way out

    def _release_marks(self) -> None:
        """Set the marks left in the inbox once the loop has stopped (their waits end)."""
        while True:
            try:
                key, payload, _ = self.inbox.get_nowait()
            except queue.Empty:
                return
            if key == _MARK:
                payload.set()

    def take_lag(self) -> float:
        """The longest message wait since the last call (see `lag_s`)."""
        lag, self.lag_s = self.lag_s, 0.0
        return lag

    def forget(self, session_id: str) -> None:
        """Drop the pacing of a session this instance has stopped labelling."""
        self._last_feedback.pop(session_id, None)
        self._last_token_check.pop(session_id, None)

    def tick(self, timeout: float = TICK_S) -> None:
        """Deliver what arrived, advance every session, publish events and feedback."""
        messages = self._collect(timeout)
        now = self.clock()
        lag = now - messages[0][2] if messages else 0.0
        self.lag_s = max(self.lag_s, lag)
        self.load.waited(lag, now, len(messages))
        marks = [payload for key, payload, _ in messages if key == _MARK]
        try:
            self._tick(messages, now)
        finally:
            for done in marks:  # set even if the tick failed: its messages were taken
                done.set()
            done_at = self.clock()
            self.load.add(done_at - now, done_at)

    def _tick(self, messages: list[tuple[str, bytes, float]], now: float) -> None:
        by_session: dict[str, list[tuple[str, bytes]]] = defaultdict(list)
        routes = self.ros_routes
        for key, payload, _ in messages:
            if key == _MARK:
                continue
            session_id = session_of(key)
            kind = "samples"
            if session_id is None and key in routes:
                session_id, kind = routes[key]
                self.stats["ros_messages"] += 1
            by_session[session_id or ""].append((kind, payload))
        self.stats["messages"] += sum(len(batch) for batch in by_session.values())
        sessions = self.owned.snapshot()
        self._receive(by_session, sessions, now)
        for session_id, batch in self._advance(by_session, sessions, now).items():
            self.publish(session_id, "labels", batch, sessions[session_id].seal_of("labels"))
        if now >= self._next_feedback_pass:  # a look at every session ten times a second
            self._next_feedback_pass = now + _FEEDBACK_PASS_S / _FEEDBACK_SLICES
            part = self._feedback_slice = (self._feedback_slice + 1) % _FEEDBACK_SLICES
            if part == 0:
                self._forget_old_notices(now)
            # By place in the snapshot (in the order the sessions came), which shifts
            # only as sessions come and go: at worst a session waits a pass more.
            for session_id, core in islice(sessions.items(), part, None, _FEEDBACK_SLICES):
                self._maybe_feedback(session_id, core, now)

    def _collect(self, timeout: float) -> list[tuple[str, bytes, float]]:
        try:
            messages = [self.inbox.get(timeout=timeout)]
        except queue.Empty:
            return []
        while len(messages) < _TICK_MESSAGES:
            try:
                messages.append(self.inbox.get_nowait())
            except queue.Empty:
                break
        return messages

    def _receive(self, by_session: dict[str, list[tuple[str, bytes]]],
                 sessions: dict[str, SessionCore],
                 now: float) -> None:
        """Decode and deliver each session's messages; a session looked up on the way
        (rebuilt, taken over) is added to ``sessions``."""
        found = []
        for session_id, payloads in by_session.items():
            core = sessions.get(session_id) or self._lookup(session_id, len(payloads))
            if core is not None:
                sessions[session_id] = core
                found.append((session_id, core, payloads))
        with self.busy.timed("decode_s"):  # timed once a tick: timing costs too
            delivered = []
            for session_id, core, payloads in found:
                try:
                    delivered.append((core, self._decode(core, payloads)))
                except Exception:  # a bug with one session's messages costs it alone
                    log.exception("the messages of session %s could not be decoded",
                                  session_id)
            if not delivered:
                return
            # Good traffic is the rule: one test over every session's rows of this tick
            # instead of one per message; rows are checked one by one only when it fails.
            usable = all_usable(np.concatenate([rows for _, rows in delivered]))
            for core, rows in delivered:
                self.stats["samples"] += len(rows)
                with core.lock:
                    core.receive(rows, now, usable=usable)  # the messages of a tick as one batch

    def _advance(self, by_session: dict[str, list[tuple[str, bytes]]],
                 sessions: dict[str, SessionCore], now: float) -> dict[str, list[dict]]:
        """The new events of every session that got rows or has rows waiting."""
        events: dict[str, list[dict]] = {}
        due: list[tuple[str, SessionCore]] = []
        with self.busy.timed("label_s"):
            for session_id, core in sessions.items():
                if session_id in by_session or core.has_waiting:
                    with core.lock:
                        if core.state != SessionState.ACTIVE:
                            continue
                        events[session_id] = core.advance(now, label=False)
                        if core.label_due:
                            due.append((session_id, core))
            _label(due, events)
        return events

    def _lookup(self, session_id: str, n_messages: int) -> SessionCore | None:
        """The core for messages of a session not labelled here yet, if this instance
        owns it (or takes it over); the messages are counted otherwise."""
        state = self.owned.known.get(session_id)
        now = self.clock()
        if state == ELSEWHERE:
            # Its samples came here: its owner may be gone. Asked once a second at most.
            if now - self._last_owner_check.get(session_id, -np.inf) < _NOTICE_S:
                self.stats["other_instance_messages"] += n_messages
                return None
            self._last_owner_check[session_id] = now
        if state in (SessionState.ACTIVE, ELSEWHERE):
            try:
                return self.owned.get(session_id)
            except OwnedElsewhere as moved:
                self.stats["other_instance_messages"] += n_messages
                self._tell_where(session_id, moved.owner, n_messages)
                return None
            except Exception:
                log.exception("session %s could not be rebuilt", session_id)
                return None
        if state is None:
            # Not a session of this service: no answer, or a flood would be amplified.
            self.stats["unknown_session_messages"] += n_messages
            return None
        self.stats["ended_session_messages"] += n_messages
        if not self.sealed and now - self._last_notice.get(session_id, -np.inf) >= _NOTICE_S:
            self._last_notice[session_id] = now
            self.publish(session_id, "labels", [{
                "type": "rejected", "count": n_messages,
                "reasons": ["the session has ended"]}], None)
        return None

    def _tell_where(self, session_id: str, owner, n_messages: int) -> None:
        """Say where the session is labelled to a rig that streams it here (a fixed
        endpoint, not the one its start answered), once a second at most (the owner is
        looked up no more often); unsealed only, as for an ended session."""
        if self.sealed or not self.alone or owner is None or not owner.endpoints:
            return
        self.publish(session_id, "labels", [{
            "type": "rejected", "count": n_messages,
            "reasons": [f"the session is labelled by instance {owner.name}: connect to "
                        f"{owner.endpoints[0]}, the endpoint of its state"]}], None)

    def _decode(self, core: SessionCore, messages: list[tuple[str, bytes]]) -> np.ndarray:
        """The readable rows of one session's messages; the unreadable ones refused."""
        if core.ros is not None or any(kind != "samples" for kind, _ in messages):
            return self._decode_ros(core, messages)
        readable = []
        for _, payload in messages:
            if core.seals is not None:
                try:
                    payload = self._open(core, payload)
                except SealError as e:
                    self.stats["unsealed_messages"] += 1
                    with core.lock:
                        core.refuse(1, [f"payload: {e}"])
                    continue
            decoded = decode(payload)
            if decoded.problems:
                if not len(decoded.rows):
                    self.stats["unreadable_messages"] += 1
                with core.lock:
                    core.refuse(decoded.refused, decoded.problems)
            readable.append(decoded.rows)
        return np.concatenate(readable) if readable else np.zeros((0, ROW_WIDTH))

    def _decode_ros(self, core: SessionCore, messages: list[tuple[str, bytes]]) -> np.ndarray:
        """The rows a ROS-fed session's pose and wrench messages complete (CDR carries no
        seal: docs/ros2.md says what protects these keys).

        The messages of each kind are decoded at once, the wrench's first: a feed makes
        its rows from the stamps, whatever the order the two streams came in, so
        poses that came with the wrench after them are complete in this tick."""
        by_kind: dict[str, list[bytes]] = {"wrench": [], "pose": [], "samples": []}
        for kind, payload in messages:
            by_kind[kind].append(payload)
        with core.lock:
            if core.ros is None:  # sample rows sent to a session of ROS keys, or the reverse
                core.refuse(len(messages), ["the session takes its samples from its "
                                            "samples_key, not from ROS keys"])
                return np.zeros((0, ROW_WIDTH))
            refused = ["sample rows on samples_key: the session takes its samples from its "
                       "ROS keys"] * len(by_kind.pop("samples"))
            rows = []
            for kind, payloads in by_kind.items():
                if payloads:
                    made, why = core.ros.take(kind, payloads)
                    rows.append(made)
                    refused += why
            if refused:
                core.refuse(len(refused), refused)
        return np.concatenate(rows) if rows else np.zeros((0, ROW_WIDTH))

    def _open(self, core: SessionCore, payload: bytes) -> bytes:
        """A samples payload opened; a seal that does not verify is tried again with the
        session's stored token if that has changed (once a second at most): a repeated
        start that another instance answered gave the rig a new one."""
        try:
            return core.seal_of("samples").open(payload)
        except WrongKey:
            session_id, now = core.setup.id, self.clock()
            if now - self._last_token_check.get(session_id, -np.inf) < _NOTICE_S:
                raise
            self._last_token_check[session_id] = now
            hashed = self.owned.token_hash(session_id)
            if hashed is None or bytes.fromhex(hashed) == core.token_digest:
                raise
            with core.lock:
                core.reseal(bytes.fromhex(hashed))
            return core.seal_of("samples").open(payload)

    def _forget_old_notices(self, now: float) -> None:
        """Drop the pacing of notices and owner checks older than their second: one
        entry per session ever seen would grow for as long as the service runs."""
        for paced in (self._last_notice, self._last_owner_check):
            if len(paced) > 1000:
                for session_id in [k for k, at in paced.items() if now - at >= _NOTICE_S]:
                    del paced[session_id]

    def _maybe_feedback(self, session_id: str, core: SessionCore, now: float) -> None:
        last = self._last_feedback.get(session_id, -np.inf)
        if now - last < _FEEDBACK_S or core.state != SessionState.ACTIVE:
            return
        with self.busy.timed("feedback_s"), core.lock:
            feedback = core.compute_feedback(force=now - last >= _FEEDBACK_AT_LEAST_S)
        if feedback is not None:
            self._last_feedback[session_id] = now
            self.publish(session_id, "feedback", feedback, core.seal_of("feedback"))


def _label(due: list[tuple[str, SessionCore]], events: dict[str, list[dict]]) -> None:
    """Label every ready session in one batch (see StreamingLabeller.label_many), and
    again for the sessions whose burst readies another window, one window a round."""
    locks = [core.lock for _, core in due]
    for lock in locks:  # only the work thread ever holds more than one session lock
        lock.acquire()
    try:
        while due:
            labelled = StreamingLabeller.label_many([core.labeller for _, core in due])
            for (session_id, core), batch in zip(due, labelled, strict=True):
                events[session_id] = events.get(session_id, []) + core.record_labels(batch)
            due = [(session_id, core) for session_id, core in due if core.push_next()]
    finally:
        for lock in locks:
            lock.release()
