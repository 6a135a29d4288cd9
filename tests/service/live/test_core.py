"""The live session core: order, duplicates, gaps, refusals, restart, feedback."""

import gc
import tracemalloc

import numpy as np
import pytest

from mdssb import analysis, synthetic, teeth
from mdssb.stream import StreamingLabeller
from service.live.core import RESUME_GRACE_S, SessionCore, SessionSetup
from service.store.states import SessionState
from service.tools.rig import rows_of


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(11, seed=41)


@pytest.fixture(scope="module")
def prevalence(fitted, expert_groups):
    """The experts' table by movement, what a session's feedback compares with."""
    return analysis.prevalence_by_movement(
        fitted.sample_labels_, expert_groups, [p.kind for p in fitted.primitives_],
        n_bootstrap=200)


def session(fitted, prevalence, e, lookahead_s=1.0, now=0.0, **setup):
    tooth = teeth.tooth(e.tooth)
    setup = SessionSetup(id="s", tooth=tooth.fdi, group=tooth.group, tooth_name=tooth.name,
                         lookahead_s=lookahead_s, tooth_frame=e.tooth_frame, **setup)
    return SessionCore(setup, fitted, prevalence, now=now)


def feed(live, batches, clock=None):
    """Receive each batch at a clock that moves like the samples' own time."""
    events = []
    for batch in batches:
        now = batch[-1, 1] if clock is None else clock(batch)
        live.receive(batch, now)
        events += live.advance(now)
    return events


def batched(rows, rng, largest=30):
    out, i = [], 0
    while i < len(rows):
        j = min(i + int(rng.integers(1, largest)), len(rows))
        out.append(rows[i:j])
        i = j
    return out


def reference_labels(fitted, e, batches):
    """The labels of a plain labeller pushed the same batches in order."""
    labeller = StreamingLabeller(fitted, 1.0, tooth_frame=e.tooth_frame)
    events = []
    for b in batches:
        events += labeller.push(b[:, 1], b[:, 2:5], b[:, 5:9], b[:, 9:12], b[:, 12:15])
    events += labeller.end()
    return [ev["cluster"] for ev in events if ev["type"] == "segment"]


def agreement(a, b):
    assert len(a) == len(b)
    return np.mean(np.asarray(a) == np.asarray(b))


def segments(events):
    return [ev for ev in events if ev["type"] == "segment"]


def stored_seqs(live):
    rows = live.take_unstored()
    return [] if rows is None else rows[:, 0].astype(int).tolist()


def test_in_order_batches_label_every_window_like_the_labeller(fitted, prevalence, recording):
    live = session(fitted, prevalence, recording)
    assert live.state is SessionState.ACTIVE
    rows = rows_of(recording)
    batches = batched(rows, np.random.default_rng(0))
    events = feed(live, batches)
    events += live.end(now=1e9)
    assert live.state is SessionState.ENDED and live.snapshot()["state"] is SessionState.ENDED
    windows = segments(events)
    assert [ev["segment"] for ev in windows] == list(range(len(windows)))
    assert [ev["cluster"] for ev in windows] == reference_labels(fitted, recording, batches)
    assert stored_seqs(live) == list(range(len(rows)))
    assert live.counts["duplicates"] == live.counts["gaps"] == live.counts["rejected"] == 0
    assert events[-1]["type"] == "ended" and events[-1]["last_seq"] == len(rows) - 1
    assert live.snapshot()["labels"]["segment_labels"] == [ev["cluster"] for ev in windows]


def test_a_long_session_holds_tens_of_bytes_a_sample_not_a_set_entry(fitted, prevalence):
    # A class of 2-hour sessions: what a session keeps per sample must be the events it
    # replays (about 20 bytes a sample), not a Python int in a set per seq (over 100).
    e = synthetic.extraction(11, seed=41, duration_s=120)
    live, rows = session(fitted, prevalence, e), rows_of(e)
    tracemalloc.start()
    try:
        for i in range(0, len(rows), 100):
            if i == 3000:
                before = tracemalloc.get_traced_memory()[0]
            live.receive(rows[i:i + 100], i / 100)
            live.advance(i / 100)
            live.take_unstored()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert live.counts["stored"] == len(rows) and live.labeller.n_segments > 100
    assert grown / (len(rows) - 3000) < 50
    live.receive(rows[5000:5010], 200.0)  # and a seq seen long ago is still a duplicate
    assert live.counts["duplicates"] == 10


def test_a_long_sessions_events_add_nothing_for_the_garbage_collector_to_walk(fitted,
                                                                           prevalence):
    # Every full collection walks every container object and holds up labelling while
    # it does: a segment event kept as a dict of lists is five of them a second, which
    # a class of 250 half-hour sessions would make two million.
    e = synthetic.extraction(11, seed=41, duration_s=120)
    live, rows = session(fitted, prevalence, e), rows_of(e)
    for i in range(0, len(rows), 100):
        if i == 3000:
            gc.collect()
            before, windows = len(gc.get_objects()), live.labeller.n_segments
        live.receive(rows[i:i + 100], i / 100)
        live.advance(i / 100)
        live.take_unstored()
    gc.collect()
    grown, windows = len(gc.get_objects()) - before, live.labeller.n_segments - windows
    assert windows > 80 and len(live.events) > windows
    assert grown < windows / 2


def test_a_resent_batch_is_a_duplicate_and_is_stored_once(fitted, prevalence, recording):
    live = session(fitted, prevalence, recording)
    rows = rows_of(recording)[:600]
    events = feed(live, [rows[:300], rows[200:400], rows[400:]])
    assert live.counts["duplicates"] == 100
    notice = [ev for ev in events if ev["type"] == "duplicate"]
    assert notice == [{"type": "duplicate", "count": 100, "from_seq": 200, "to_seq": 299}]
    assert stored_seqs(live) == list(range(600))
    assert live.counts["stored"] == 600 and live.counts["received"] == 700


def test_reordered_batches_within_the_lookahead_are_labelled_in_order(fitted, prevalence,
                                                                      recording):
    rows = rows_of(recording)
    batches = batched(rows, np.random.default_rng(1), largest=20)
    swapped = list(batches)
    for i in range(0, len(swapped) - 1, 7):  # every 7th pair arrives the other way round
        swapped[i], swapped[i + 1] = swapped[i + 1], swapped[i]
    live = session(fitted, prevalence, recording)
    # A late batch arrives within 50 ms of wall time and signal: well inside 1 s.
    events = feed(live, swapped, clock=lambda b: float(b[:, 1].max()))
    events += live.end(now=1e9)
    assert not [ev for ev in events if ev["type"] == "gap"]
    assert live.counts["reordered"] > 0
    # Released in other batches than they came in, so equal within the filter's edges.
    labels = [ev["cluster"] for ev in segments(events)]
    assert agreement(labels, reference_labels(fitted, recording, batches)) >= 0.95
    assert sorted(stored_seqs(live)) == list(range(len(rows)))


def test_missing_rows_become_a_gap_and_a_late_row_is_kept_but_not_labelled(
        fitted, prevalence, recording):
    rows = rows_of(recording)[:1500]
    live = session(fitted, prevalence, recording)
    events = feed(live, [rows[:500], rows[510:520]])
    assert not [ev for ev in events if ev["type"] == "gap"]  # still waiting for 500..509
    events = feed(live, [rows[520:700]])  # 1.8 s of signal past the hole: waited enough
    assert [ev for ev in events if ev["type"] == "gap"] == [
        {"type": "gap", "from_seq": 500, "to_seq": 509}]
    assert live.counts["missing"] == 10
    feed(live, [rows[500:505], rows[700:]])
    assert live.counts["late"] == 5 and live.counts["missing"] == 5
    assert sorted(stored_seqs(live)) == [*range(505), *range(510, 1500)]


def test_a_hole_is_reported_after_the_lookahead_of_wall_time(fitted, prevalence, recording):
    rows = rows_of(recording)[:300]
    live = session(fitted, prevalence, recording, lookahead_s=0.5)
    live.receive(rows[:100], now=10.0)
    live.receive(rows[101:103], now=10.0)
    assert not [ev for ev in live.advance(now=10.4) if ev["type"] == "gap"]
    assert [ev for ev in live.advance(now=10.6) if ev["type"] == "gap"] == [
        {"type": "gap", "from_seq": 100, "to_seq": 100}]


def test_bad_rows_are_refused_one_by_one_and_the_good_ones_kept(fitted, prevalence,
                                                                recording):
    rows = rows_of(recording)[:400].copy()
    rows[10, 6] = np.nan          # a NaN in the quaternion
    rows[20, 5:9] = 0.0           # a zero quaternion
    rows[30, 0] = 30.5            # a seq that is not whole
    rows[40, 1] = rows[39, 1]     # a repeated time stamp
    live = session(fitted, prevalence, recording)
    events = feed(live, [rows])
    rejected = [ev for ev in events if ev["type"] == "rejected"]
    assert sum(ev["count"] for ev in rejected) == 4 == live.counts["rejected"]
    reasons = " | ".join(r for ev in rejected for r in ev["reasons"])
    assert "seq 10: qx is not finite" in reasons
    assert "seq 20: quaternion has norm 0" in reasons
    assert "seq: 30.5 is not a whole number" in reasons
    assert "seq 40: t" in reasons and "does not follow" in reasons
    # The repeated time stamp is what the rig sent: stored, but not labelled.
    assert stored_seqs(live) == [s for s in range(400) if s not in (10, 20, 30)]


def test_an_ended_session_refuses_samples(fitted, prevalence, recording):
    rows = rows_of(recording)
    live = session(fitted, prevalence, recording)
    feed(live, [rows[:300]])
    live.end(now=5.0)
    live.receive(rows[300:310], now=6.0)
    events = live.advance(now=6.0)
    assert events == [{"type": "rejected", "count": 10, "reasons": ["the session has ended"]}]
    assert live.end(now=7.0) == []


def test_restore_from_stored_rows_continues_where_the_session_was(fitted, prevalence,
                                                                   recording):
    rows = rows_of(recording)
    first = session(fitted, prevalence, recording)
    feed(first, batched(rows[:2000], np.random.default_rng(2)))
    stored = first.take_unstored()
    again = session(fitted, prevalence, recording)
    again.restore(stored[::-1], first.counts, now=0.0)  # storage order does not matter
    # The labels the session had before the restart, exactly: what a rig was told
    # live is what the restored session says.
    assert again.labels() == first.labels()
    assert again.last_seq == first.last_seq == 1999 and again.counts == first.counts
    assert again.take_unstored() is None  # nothing to store twice
    rest = batched(rows[1990:], np.random.default_rng(3))  # the rig resends a little
    a = feed(first, rest) + first.end(now=1e9)
    b = feed(again, rest) + again.end(now=1e9)
    assert [(ev["segment"], ev["cluster"]) for ev in segments(a)] == [
        (ev["segment"], ev["cluster"]) for ev in segments(b)]
    assert again.labels() == first.labels()
    assert again.counts["duplicates"] == 10


@pytest.mark.parametrize("seed", [301, 307])
def test_a_burst_of_many_windows_is_labelled_as_a_rigs_messages_are(fitted, prevalence,
                                                                   seed):
    # A rig resending after a restart sends seconds of rows at once. (Seeds where
    # filtering the burst's windows in one chunk moved a label.)
    e = synthetic.extraction(16, seed=seed, duration_s=20.0)
    rows = rows_of(e)
    live = session(fitted, prevalence, e)
    feed(live, [rows[i:i + 5] for i in range(0, len(rows), 5)])
    live.end(now=1e9)
    burst = session(fitted, prevalence, e)
    feed(burst, [rows[:600], rows[600:1050], rows[1050:]])
    burst.end(now=1e9)
    assert burst.labels() == live.labels()


def test_after_a_rebuild_a_hole_waits_for_the_rig_to_resend_it(fitted, prevalence,
                                                               recording):
    # A restart: rows 0-999 were stored, 1000-1299 reached nobody, and the rig goes on
    # from 1300 before it notices and resends from resume_from.
    rows = rows_of(recording)[:1600]
    first = session(fitted, prevalence, recording)
    feed(first, [rows[i:i + 5] for i in range(0, 1000, 5)])
    stored, counts = first.take_unstored(), dict(first.counts)
    again = session(fitted, prevalence, recording)
    again.restore(stored, counts, now=100.0)
    events = []
    for i in range(1300, 1600, 5):  # three seconds of rows past the hole, in real time
        now = 100.0 + (i - 1300) / 100
        again.receive(rows[i:i + 5], now)
        events += again.advance(now)
    assert again.last_seq == 1599 and again.resume_from == 1000
    assert again.snapshot()["resume_from"] == 1000
    for i in range(1000, 1600, 5):  # the rig resumes
        again.receive(rows[i:i + 5], 103.5)
        events += again.advance(103.5)
    events += again.end(now=200.0)
    assert not [e for e in events if e["type"] == "gap"]
    assert again.counts["gaps"] == again.counts["missing"] == 0
    assert again.counts["duplicates"] == 300  # 1300-1599 came twice
    reference = session(fitted, prevalence, recording)  # every row in order, no restart
    feed(reference, [rows[i:i + 5] for i in range(0, 1600, 5)])
    reference.end(now=1e9)
    assert again.labels() == reference.labels()
    assert again.snapshot()["resume_from"] is None  # ended

    # A rig that never resends: the hole is reported once the grace is over.
    later = session(fitted, prevalence, recording)
    later.restore(stored, counts, now=100.0)
    later.receive(rows[1300:1305], 101.0)
    assert later.advance(101.0) == []
    gap = later.advance(100.0 + RESUME_GRACE_S + 0.01)
    assert {"type": "gap", "from_seq": 1000, "to_seq": 1299} in gap
    assert later.resume_from == 1305


@pytest.mark.parametrize("code, seed", [(11, 61), (16, 62), (23, 63), (36, 64), (44, 65),
                                        (21, 66)])
def test_a_restored_session_has_exactly_the_labels_it_had_live(fitted, prevalence, code,
                                                               seed):
    e = synthetic.extraction(code, seed=seed, duration_s=30.0)
    rows = rows_of(e)
    live = session(fitted, prevalence, e)
    feed(live, [rows[i:i + 5] for i in range(0, 2500, 5)])  # a rig's 50 ms messages
    again = session(fitted, prevalence, e)
    again.restore(live.take_unstored(), live.counts, now=0.0)
    assert again.labels() == live.labels()


def test_a_jump_of_minutes_in_t_is_refused_and_labelling_goes_on(fitted, prevalence,
                                                                 recording):
    rows = rows_of(recording)[:600].copy()
    rows[250, 1] += 1e9  # a clock error: one sample 30 years on
    live = session(fitted, prevalence, recording)
    events = feed(live, [rows[i:i + 5] for i in range(0, 600, 5)], clock=lambda b: 0.0)
    events += live.end(now=1e9)
    rejected = [ev for ev in events if ev["type"] == "rejected"]
    assert sum(ev["count"] for ev in rejected) == 1
    assert "seq 250: t" in rejected[0]["reasons"][0]
    assert "within 60 s (wrong units?)" in rejected[0]["reasons"][0]
    # The samples after it follow the last good one and are labelled: 6 s, 6 windows.
    assert [ev["segment"] for ev in segments(events)] == list(range(6))


def test_feedback_compares_the_student_with_the_experts(fitted, prevalence, recording):
    live = session(fitted, prevalence, recording)
    # Nothing is said before a window is labelled, even when asked to report anyway.
    assert live.compute_feedback() is None and live.compute_feedback(force=True) is None
    feed(live, [rows_of(recording)[:300]])
    first = live.compute_feedback()
    assert 0 < first["n_samples"] < 1000 and not first["evidence"] and first["new"]
    assert first["summary"].startswith("Keep going")
    assert live.compute_feedback() is None  # nothing new labelled
    feed(live, [rows_of(recording)[300:1500]])
    during = live.compute_feedback()
    assert during["evidence"] and not during["final"] and during["new"]
    assert during["n_samples"] == live.labeller.n_segments * fitted.l_seg
    # The student's shares are all of the labeller's instances, by movement kind (summed
    # as they come: the first feedback had some of them already).
    assert during["student"] == shares(live, during)
    row = prevalence["groups"].index("incisor")
    assert during["experts"]["twist"]["value"] == pytest.approx(
        prevalence["values"][row][prevalence["movements"].index("twist")])
    feed(live, [rows_of(recording)[1500:]])
    live.end(now=1e9)
    final = live.compute_feedback(force=True)
    assert final["final"] and final["new"]
    assert "so far" not in final["summary"] and "of your motion matched" in final["summary"]
    assert final["n_samples"] == live.labeller.n_segments * fitted.l_seg
    assert final["student"] == shares(live, final)


def shares(live, feedback):
    explained = {}
    for event in live.labeller.primitives:
        explained[event["kind"]] = explained.get(event["kind"], 0) + event["end"] - event["start"]
    return {k: pytest.approx(explained.get(k, 0) / feedback["n_samples"])
            for k in feedback["movements"]}


def test_a_seq_beyond_the_cap_is_refused_never_stored_and_makes_no_gap(fitted, prevalence,
                                                                       recording):
    rows = rows_of(recording)[:600]
    forged = rows[300:301].copy()
    forged[0, 0] = 1e12  # the forged row of the finding
    live = session(fitted, prevalence, recording)
    assert live.setup.max_samples == 720_000  # 2 h at 100 Hz
    events = feed(live, [rows[:300], forged, rows[300:]]) + live.end(now=1e9)
    rejected = [ev for ev in events if ev["type"] == "rejected"]
    assert [ev["count"] for ev in rejected] == [1]
    assert rejected[0]["reasons"] == [
        "seq 1000000000000: beyond the session's 720,000 samples (seq 0 to 719,999)"]
    assert not [ev for ev in events if ev["type"] == "gap"]
    assert live.counts["missing"] == live.counts["gaps"] == 0
    assert live.counts["stored"] == 600 and live.last_seq == 599
    assert stored_seqs(live) == list(range(600))
    assert events[-1] == {"type": "ended", "segments": 6, "last_seq": 599}


def test_samples_past_the_cap_are_refused(fitted, prevalence, recording):
    rows = rows_of(recording)[:800]
    live = session(fitted, prevalence, recording, max_samples=500)
    events = feed(live, [rows[i:i + 50] for i in range(0, 800, 50)])
    assert live.counts["stored"] == 500 and live.counts["rejected"] == 300
    assert live.last_seq == 499 and stored_seqs(live) == list(range(500))
    reasons = [r for ev in events if ev["type"] == "rejected" for r in ev["reasons"]]
    assert reasons[0] == "seq 500: beyond the session's 500 samples (seq 0 to 499)"
    # Out of order or resent, a row past the cap is refused all the same.
    live.receive(rows[[650, 10, 499]], now=9.0)
    assert live.advance(now=9.0)[-2:] == [
        {"type": "duplicate", "count": 2, "from_seq": 10, "to_seq": 499},
        {"type": "rejected", "count": 1,
         "reasons": ["seq 650: beyond the session's 500 samples (seq 0 to 499)"]}]
    assert live.counts["missing"] == 0 and live.take_unstored() is None


def test_a_restore_leaves_out_stored_rows_beyond_the_cap(fitted, prevalence, recording):
    rows = rows_of(recording)[:600].copy()
    rows[599, 0] = 1e12  # stored before the cap existed
    again = session(fitted, prevalence, recording)
    again.restore(rows, {}, now=0.0)
    assert again.last_seq == 598 and again.counts["missing"] == 0


def test_a_session_is_idle_once_no_new_sample_came_for_idle_s(fitted, prevalence,
                                                              recording):
    rows = rows_of(recording)[:300]
    live = session(fitted, prevalence, recording, now=100.0)
    # From its start: a session nobody streams to is idle too.
    assert live.idle_since == 100.0 and live.idle_left(now=104.0, idle_s=10.0) == 6.0
    assert not live.is_idle(now=109.9, idle_s=10.0) and live.is_idle(now=110.0, idle_s=10.0)
    live.receive(rows[:100], now=105.0)
    assert live.idle_since == 105.0 and not live.is_idle(now=110.0, idle_s=10.0)
    # Resent, refused or beyond the cap: only a new sample counts as activity.
    bad = rows[100:101].copy()
    bad[0, 6] = np.nan
    live.receive(rows[:100], now=108.0)
    live.receive(bad, now=108.0)
    assert live.idle_since == 105.0 and live.is_idle(now=115.0, idle_s=10.0)
    live.end(now=116.0)
    assert not live.is_idle(now=1e9, idle_s=10.0)  # an ended session is not idle
    again = session(fitted, prevalence, recording, now=0.0)
    again.restore(rows[:100], {}, now=500.0)  # rebuilt: idle from the rebuild on
    assert again.idle_since == 500.0
