"""One live student session: put samples in order, keep them once, label, feed back.

`SessionCore` is the transport-independent core of the live path: the bridge
(`service.live.bridge`) hands it decoded rows and publishes what it returns; the
session's row in the database is `service.store.models.LiveSession`. It holds no Zenoh
or database code, so every rule below is tested directly.

Rules (documented in docs/live.md):

- Every usable row is kept once, whatever its order: a ``seq`` seen before is a
  duplicate, counted and reported, never stored twice.
- Rows are labelled in ``seq`` order. A row whose predecessors are missing waits
  until they come, at most ``lookahead_s`` (of wall time after it arrived, or of
  signal after it); then the missing ones are reported as a
  ``gap`` and labelling goes on. A missing row that turns up later is stored (the
  recording stays complete) but not labelled: its window has been labelled.
- After a rebuild (`restore`: a restart, a takeover), a hole before the rows that come
  waits `RESUME_GRACE_S` instead: the rows of the downtime are in the rig's buffer, and a
  rig that resumes sends them again from `resume_from`. Labelled in order, the session
  stores the labels it would have stored without the restart.
- A row whose ``t`` does not follow the last labelled sample's is refused for
  labelling (and reported); it stays stored, since it is what the rig sent.
- A session holds at most ``max_samples`` samples: a row whose ``seq`` is
  ``max_samples`` or more is refused (a ``rejected`` reason naming its ``seq``), never
  stored and never the end of a gap. As each ``seq`` is kept once, this bounds both the
  samples stored and the ``seq`` range, so ``missing`` stays below ``max_samples``.
- A session is idle once no new sample was stored for ``idle_s`` (duplicates and
  refused rows do not count), from its start, its last new sample or its rebuild
  (`restore`), whichever is last (`idle_since`); the bridge then ends it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from mdssb import analysis
from mdssb.stream import StreamingLabeller
from service.live.event_log import EventLog
from service.live.ros_feed import RosFeed
from service.live.sealing import Seal, session_seals
from service.live.wire import check_rows
from service.store.states import SessionState

#: Largest step of ``t`` between consecutive samples that is taken for labelling.
MAX_STEP_S = 60.0
#: Reasons quoted in one ``rejected`` event; the count covers them all.
_QUOTED_REASONS = 5
#: Samples a session holds at most unless told otherwise: 2 h at 100 Hz (the service's
#: default of ``MDSSB_SESSION_MAX_SAMPLES``).
MAX_SAMPLES = 720_000
#: How long, after a rebuild, a hole waits for the rig to resend it (wall time): a
#: restart's downtime, the rig noticing it and reading `SessionCore.resume_from`.
RESUME_GRACE_S = 15.0
#: Rate of the motion each segment event carries (`StreamingLabeller`'s ``motion_hz``):
#: enough for a scrolling plot of a hand's motion, 30 numbers a second with 3 channels.
MOTION_HZ = 10.0


@dataclass(frozen=True)
class SessionSetup:
    """What a session is about, fixed when it starts."""

    id: str
    tooth: int
    group: str
    tooth_name: str
    lookahead_s: float = 1.0
    tooth_frame: dict | None = None
    #: SHA-256 of the session's token when its payloads are sealed (service.live.sealing).
    token_digest: bytes | None = None
    #: Samples the session holds at most: ``seq`` 0 to ``max_samples - 1``.
    max_samples: int = MAX_SAMPLES
    #: A session fed by ROS 2 (`service.live.ros_feed`): ``pose_key``, ``wrench_key``,
    #: ``pose_type``, ``frame_id``; None for a rig that sends sample rows.
    ros: dict | None = None


def _follows(t: list[float], last: float) -> bool:
    """Whether every time of ``t`` follows the one before it (the first ``last``, -inf
    for none) by more than 0 and at most `MAX_STEP_S`."""
    previous = last
    for ti in t:
        if not (ti > previous and (ti - previous <= MAX_STEP_S or previous == -np.inf)):
            return False
        previous = ti
    return True


class _SeenSeqs:
    """The ``seq`` values a session has seen: a byte per ``seq`` up to the largest seen.

    A set of ints costs about 60 bytes an entry: a 2-hour session's 720,000 samples would
    hold over 40 MB for nothing but its duplicate check; here they hold 720 KB.
    """

    __slots__ = ("_flags",)

    def __init__(self):
        self._flags = bytearray()

    def __contains__(self, seq: int) -> bool:
        return seq < len(self._flags) and self._flags[seq] == 1

    def add_range(self, lo: int, hi: int) -> None:
        """Mark ``lo`` to ``hi - 1`` seen."""
        if hi > len(self._flags):
            self._flags.extend(bytes(hi - len(self._flags)))
        self._flags[lo:hi] = b"\x01" * (hi - lo)


def _counts() -> dict[str, int]:
    return {"received": 0, "stored": 0, "duplicates": 0, "reordered": 0, "late": 0,
            "gaps": 0, "missing": 0, "rejected": 0}


class SessionCore:
    """The state of one live session.

    Not thread-safe by itself: callers hold :attr:`lock` around every call.

    Parameters
    ----------
    setup : SessionSetup
    model : MDSSB
        The fitted library the session is labelled with.
    expert_movements : dict
        The library's prevalence table by movement kind
        (`mdssb.analysis.prevalence_by_movement`): what the feedback compares with.
    now : float
        When the session starts, on the caller's monotonic clock (see `idle_since`).
    """

    def __init__(self, setup: SessionSetup, model, expert_movements: dict,
                 now: float = 0.0):
        self.setup = setup
        self.model = model
        self.expert_movements = expert_movements
        #: The `Seal` of each of the session's keys; None when payloads are plain.
        self.seals: dict[str, Seal] | None
        self.reseal(setup.token_digest)
        self.labeller = StreamingLabeller(model, setup.lookahead_s,
                                          tooth_frame=setup.tooth_frame, motion_hz=MOTION_HZ)
        #: What turns the messages of a session fed by ROS 2 into rows; None otherwise.
        self.ros = None if setup.ros is None else RosFeed(setup.ros["pose_type"],
                                                          setup.ros.get("frame_id"))
        self.lock = threading.Lock()
        self.state = SessionState.ACTIVE
        self.counts = _counts()
        self.last_seq: int | None = None
        #: Everything reported, in order: the SSE replay, stored at the end.
        self.events = EventLog()
        self.feedback: dict | None = None
        #: When the session started, last stored a new sample or was rebuilt.
        self.idle_since = now
        self._seen = _SeenSeqs()
        self._max_seen = -1
        self._next_seq = 0
        self._waiting: dict[int, tuple[np.ndarray, float]] = {}
        self._unstored: list[np.ndarray] = []  # blocks of rows not yet stored
        self._in_order: list[np.ndarray] = []  # blocks taken in order, not yet released
        self._last_t = -np.inf
        self._unlabelled: list[np.ndarray] = []  # in order, waiting for a window to be ready
        #: Rows were pushed to the labeller and a window is ready to be labelled.
        self.label_due = False
        self._refusals: list[str] = []
        self._refused = 0
        self._duplicates: list[int] = []
        self._labelled_since_feedback = True
        #: Samples each primitive's instances explain, over the first `_explained_to`.
        self._explained = np.zeros(len(model.primitives_))
        self._explained_to = 0
        #: Until when a hole waits for a resend rather than the look-ahead (`restore`).
        self._grace_until = -np.inf

    def reseal(self, token_digest: bytes | None) -> None:
        """Seal with the keys of another token (a new one given for the session), or
        not at all (None)."""
        self.seals = session_seals(self.setup.id, token_digest) if token_digest else None
        #: SHA-256 of the token the session is sealed with now.
        self.token_digest = token_digest

    def seal_of(self, kind: str) -> Seal | None:
        """The `Seal` of the session's key of ``kind``, or None when payloads are plain."""
        return self.seals[kind] if self.seals else None

    # -- input ------------------------------------------------------------------------

    def receive(self, rows: np.ndarray, now: float, *, usable: bool = False) -> None:
        """Take decoded rows (n, 15); call :meth:`advance` to get the events.

        ``usable`` says the caller has found every row usable (`service.live.wire.all_usable`)
        already, for example in one test over many sessions' rows.
        """
        self.counts["received"] += len(rows)
        if self.state != SessionState.ACTIVE:
            self.refuse(len(rows), ["the session has ended"])
            return
        if not usable:
            good, problems = check_rows(rows)
            if problems:
                self.refuse(len(problems), problems)
                rows = rows[good]
        self._accept(self._within_cap(rows), now)

    def refuse(self, count: int, reasons: list[str]) -> None:
        """Count samples (or messages) that could not be used, for the next event."""
        self.counts["rejected"] += count
        self._refused += count
        room = _QUOTED_REASONS - len(self._refusals)
        self._refusals.extend(reasons[:max(room, 0)])

    def _within_cap(self, rows: np.ndarray) -> np.ndarray:
        """``rows`` without those whose ``seq`` is beyond `SessionSetup.max_samples`,
        which are refused."""
        cap = self.setup.max_samples
        if len(rows) == 0 or max(rows[:, 0].tolist()) < cap:  # no numpy call for 5 rows
            return rows
        over = rows[:, 0] >= cap
        self.refuse(int(over.sum()), [
            f"seq {int(seq)}: beyond the session's {cap:,} samples (seq 0 to {cap - 1:,})"
            for seq in rows[over, 0][:_QUOTED_REASONS]])
        return rows[~over]

    def _accept(self, rows: np.ndarray, now: float) -> None:
        if len(rows) == 0:
            return
        first, last = self._next_seq, self._next_seq + len(rows)
        if (not self._waiting and first == self._max_seen + 1
                and rows[:, 0].tolist() == list(range(first, last))):
            # The usual case, the next rows in order: taken as one block (compared as
            # Python numbers: numpy's fixed cost is most of the time of a 5-row message).
            self._seen.add_range(first, last)
            self._unstored.append(rows)
            self._in_order.append(rows)
            self.counts["stored"] += len(rows)
            self._next_seq = last
            self._max_seen = self.last_seq = last - 1
            self.idle_since = now
            return
        for row in rows:
            seq = int(row[0])
            if seq in self._seen:
                self.counts["duplicates"] += 1
                self._duplicates.append(seq)
                continue
            self._seen.add_range(seq, seq + 1)
            self._unstored.append(row[None, :])
            self.counts["stored"] += 1
            self.idle_since = now
            if seq < self._max_seen:
                self.counts["reordered"] += 1
            self._max_seen = max(self._max_seen, seq)
            if seq >= self._next_seq:
                self._waiting[seq] = (row, now)
            else:  # its gap was reported already: keep it, its window is labelled
                self.counts["late"] += 1
                self.counts["missing"] -= 1
        if self._max_seen >= 0:
            self.last_seq = self._max_seen

    # -- work -------------------------------------------------------------------------

    def advance(self, now: float, *, final: bool = False, patient: bool = True,
                label: bool = True) -> list[dict]:
        """Put what is in order (or waited long enough) to the labeller; the new events.

        Parameters
        ----------
        now : float
            The caller's monotonic clock, as given to :meth:`receive`.
        final : bool
            The session ends: report every hole and label to the end.
        patient : bool
            False reports holes at once (used when replaying stored rows).
        label : bool
            False leaves the labelling to the caller when :attr:`label_due` (see
            :meth:`record_labels`), so it can label many sessions in one batch.
        """
        events = []
        released, self._in_order = self._in_order, []
        while True:
            while self._next_seq in self._waiting:
                released.append(self._waiting.pop(self._next_seq)[0][None, :])
                self._next_seq += 1
            if not self._waiting:
                break
            first = min(self._waiting)
            if patient and not final and not self._waited_enough(first, now):
                break
            events.append({"type": "gap", "from_seq": self._next_seq, "to_seq": first - 1})
            self.counts["gaps"] += 1
            self.counts["missing"] += first - self._next_seq
            self._next_seq = first
        if released:
            self._check_order(np.concatenate(released))
        self._push_ready(final=False)
        if label or final:
            while self.label_due:  # window by window through a burst
                events.extend(self.labeller.label())
                self.label_due = False
                self._push_ready(final=False)
        if final:
            self._push_ready(final=True)
            events.extend(self.labeller.end())
            self.label_due = False
        events.extend(self._notices())
        self.record(events)
        return events

    def record_labels(self, events: list[dict]) -> list[dict]:
        """Keep the events of a batch labelling of this session (see ``label=False``)."""
        self.label_due = False
        self.record(events)
        return events

    def record(self, events: list[dict]) -> None:
        if not events:  # most messages report nothing
            return
        if any(e["type"] in ("segment", "primitive") for e in events):
            self._labelled_since_feedback = True
        self.events.extend(events)

    def _waited_enough(self, first: int, now: float) -> bool:
        if now < self._grace_until:
            return False
        row, arrived = self._waiting[first]
        if now - arrived >= self.setup.lookahead_s:
            return True
        newest_t = max(r[1] for r, _ in self._waiting.values())
        return newest_t - row[1] >= self.setup.lookahead_s

    def _check_order(self, rows: np.ndarray) -> None:
        t = rows[:, 1]
        if _follows(t.tolist(), self._last_t):
            self._last_t = float(t[-1])
            self._unlabelled.append(rows)
            return
        # Row by row (this is the rare path): a refused row must not become the one the
        # next is compared with. A step of minutes between samples is a clock or unit
        # error, not a pause: the labeller would have to fill every window of it.
        previous, follows, last = np.empty(len(t)), np.zeros(len(t), dtype=bool), self._last_t
        for i, ti in enumerate(t.tolist()):
            previous[i] = last
            follows[i] = ti > last and (not np.isfinite(last) or ti - last <= MAX_STEP_S)
            if follows[i]:
                last = ti
        if not follows.all():
            bad = np.flatnonzero(~follows)
            self.refuse(len(bad), [
                f"seq {int(rows[i, 0])}: t {float(t[i])!r} does not follow the last sample's "
                f"{float(previous[i])!r}" + ("" if t[i] <= previous[i] else
                                              f" within {MAX_STEP_S:g} s (wrong units?)")
                for i in bad[:_QUOTED_REASONS]])
            rows = rows[follows]
        if len(rows):
            self._last_t = float(rows[-1, 1])
            self._unlabelled.append(rows)

    def _push_ready(self, final: bool) -> None:
        """Push the rows waiting for a window once one is ready (`label_due`).

        One window at most each time, as a rig's messages ready them: a push that
        readied several would filter them in one chunk and move labels near a
        threshold. Only a burst (a rig resending after a restart or a reconnection)
        brings several windows at once; the rows past the first stay for `push_next`.
        """
        # Rows wait until a window can be labelled: one push per window instead of one
        # per message, with the same events at the same moment.
        ready_at = self.labeller.ready_at
        if not self._unlabelled or not (final or ready_at is None or self._last_t >= ready_at):
            return
        rows = np.concatenate(self._unlabelled)
        if ready_at is None:  # the first row sets the windows' times
            self._push(rows[:1])
            rows, ready_at = rows[1:], self.labeller.ready_at
        cut = len(rows)
        if not final:  # up to the row that readies the window after the next one
            cut = int(np.searchsorted(rows[:, 1], ready_at + self.labeller.l_seg
                                      / self.labeller.fs, side="left"))
        self._unlabelled = [rows[cut:]] if cut < len(rows) else []
        self._push(rows[:cut])

    def _push(self, rows: np.ndarray) -> None:
        if not len(rows):
            return
        try:
            self.labeller.push(rows[:, 1], rows[:, 2:5], rows[:, 5:9], rows[:, 9:12],
                               rows[:, 12:15], label=False)
        except ValueError as e:  # rows are checked first; this is a last line of defence
            self.refuse(len(rows), [str(e)])
            return
        self.label_due = True

    def push_next(self) -> bool:
        """After the caller labelled this session (`record_labels`), push the next
        window of a burst; whether it is due for labelling again."""
        self._push_ready(final=False)
        return self.label_due

    def _notices(self) -> list[dict]:
        events = []
        if self._duplicates:
            events.append({"type": "duplicate", "count": len(self._duplicates),
                           "from_seq": min(self._duplicates), "to_seq": max(self._duplicates)})
            self._duplicates = []
        if self._refused:
            events.append({"type": "rejected", "count": self._refused,
                           "reasons": self._refusals})
            self._refused, self._refusals = 0, []
        return events

    # -- results ----------------------------------------------------------------------

    def idle_left(self, now: float, idle_s: float) -> float:
        """Seconds until the session is idle for ``idle_s`` (0 or less: it is)."""
        return self.idle_since + idle_s - now

    def is_idle(self, now: float, idle_s: float) -> bool:
        """Whether the session is active and took no new sample for ``idle_s`` (the
        bridge then ends it)."""
        return self.state == SessionState.ACTIVE and self.idle_left(now, idle_s) <= 0

    @property
    def has_waiting(self) -> bool:
        """Rows wait for a missing predecessor (the caller should advance again)."""
        return bool(self._waiting)

    def take_unstored(self) -> np.ndarray | None:
        """Rows received since the last call, to be written to storage."""
        if not self._unstored:
            return None
        rows, self._unstored = np.concatenate(self._unstored), []
        return rows

    def put_back_unstored(self, rows: np.ndarray) -> None:
        """Return rows whose write failed, so the next write takes them again."""
        self._unstored.insert(0, rows)

    def compute_feedback(self, *, force: bool = False) -> dict | None:
        """The feedback event, or None when nothing new was labelled (unless ``force``)
        and always before the first labelled window of an active session.

        Worded against the last one (`mdssb.analysis.feedback`'s ``previous``), so a
        comparison that holds reads "still ...", and ``new`` says when what it says
        changed; in the past tense once the session has ended.
        """
        if not (force or self._labelled_since_feedback):
            return None
        if self.labeller.n_segments == 0 and self.state != SessionState.ENDED:
            return None  # nothing to say before the first window is labelled
        self._labelled_since_feedback = False
        primitives = self.model.primitives_
        # Summed over the instances found since the last feedback only: a session's
        # instances grow for as long as it runs, and feedback comes twice a second.
        found = self.labeller.primitives
        for event in found[self._explained_to:]:
            self._explained[event["primitive"]] += event["end"] - event["start"]
        self._explained_to = len(found)
        explained = self._explained.copy()
        n = self.labeller.n_segments * self.labeller.l_seg
        self.feedback = {
            "type": "feedback", "n_samples": int(n),
            **analysis.feedback(explained, n, primitives, self.expert_movements,
                                self.setup.tooth, fs=self.labeller.fs,
                                final=self.state == SessionState.ENDED,
                                previous=self.feedback),
        }
        return self.feedback

    def end(self, now: float) -> list[dict]:
        """Label to the end and stop taking samples."""
        if self.state != SessionState.ACTIVE:
            return []
        events = self.advance(now, final=True)
        self.state = SessionState.ENDED
        ended = {"type": "ended", "segments": self.labeller.n_segments,
                 "last_seq": self.last_seq}
        self.record([ended])
        return [*events, ended]

    def labels(self) -> dict:
        """Segment labels and primitive instances so far."""
        return {"segment_labels": list(self.labeller.segment_labels),
                "primitives": list(self.labeller.primitives)}

    def glance(self) -> dict:
        """What a class overview shows of the session now (GET /v1/sessions, ``glance``):
        seconds labelled, the kind of the latest primitive instance, and the latest
        feedback's verdicts."""
        latest = self.labeller.primitives[-1]["kind"] if self.labeller.primitives else None
        feedback = self.feedback or {}
        return {"seconds": self.labeller.n_segments * self.labeller.l_seg / self.labeller.fs,
                "segments": self.labeller.n_segments, "movement": latest,
                "recommended": feedback.get("recommended"),
                "evidence": bool(feedback.get("evidence")),
                "assessment": feedback.get("assessment"),
                "summary": feedback.get("summary")}

    @property
    def resume_from(self) -> int:
        """The ``seq`` a rig that resumes sends from: every row before it was taken in
        order (or reported missing). ``last_seq + 1`` unless rows wait for a hole before
        them, as after a restart whose downtime the rig's rows did not reach."""
        return self._next_seq

    def snapshot(self) -> dict:
        """State, counts, ``last_seq``, ``resume_from``, labels and feedback
        (GET /v1/sessions/{id})."""
        counts = {**self.counts, "segments": self.labeller.n_segments,
                  "primitives": len(self.labeller.primitives)}
        return {"state": self.state, "last_seq": self.last_seq,
                "resume_from": self.resume_from if self.state == SessionState.ACTIVE else None,
                "counts": counts, "labels": self.labels(), "feedback": self.feedback}

    # -- restart ----------------------------------------------------------------------

    def restore(self, rows: np.ndarray, counts: dict | None, now: float) -> None:
        """Rebuild from stored rows after a restart, without reporting anything anew.

        The labels come out as they did the first time: the labeller sees the same rows
        in the same order, in pieces of half a window, so that each push readies at
        most one window as live messages do (a push that readies several filters them
        in one chunk, which moves labels near the threshold). The counts are the stored
        ones. Rows beyond `SessionSetup.max_samples` (stored under a larger cap) are left
        out. The session is idle from ``now`` on, as the time of its last sample is not
        stored.
        """
        rows = rows[rows[:, 0] < self.setup.max_samples]
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        if self.ros is not None and len(rows):  # its rows go on after the stored ones
            self.ros.next_seq, self.ros.after_t = int(rows[-1, 0]) + 1, float(rows[-1, 1])
        step = max(self.labeller.l_seg // 2, 1)
        for lo in range(0, len(rows), step):
            self._accept(rows[lo:lo + step], now)
            self.advance(now, patient=False)
        self._unstored = []
        self._refusals, self._refused, self._duplicates = [], 0, []
        self.counts.update({k: v for k, v in (counts or {}).items() if k in self.counts})
        self.events.keep(("segment", "primitive", "gap"))
        self.idle_since = now
        self._grace_until = now + RESUME_GRACE_S
