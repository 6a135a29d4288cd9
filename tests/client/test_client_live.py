"""StudentSession against the real service over Zenoh on loopback."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from mdssb_client import Conflict, ConnectionFailed, StudentSession
from support import wait_until

from mdssb import synthetic
from service.live.transport import free_port
from service.tools.rig import paced


def windows_of(t, l_seg=100, fs=100.0) -> int:
    return (int(np.floor((t[-1] - t[0]) * fs + 1e-9)) + 1) // l_seg


def stream(live, e, lo: int, hi: int, batch: int = 10, speed: float = 0.0) -> None:
    """Send samples ``lo:hi`` of ``e`` in batches, at ``speed`` x real time (0: at once)."""
    for a, b in paced(e.t[lo:hi], batch, speed):
        a, b = lo + a, lo + b
        live.send(e.t[a:b], e.position[a:b], e.quaternion[a:b], e.force[a:b], e.torque[a:b])


@pytest.mark.timeout(120)
def test_a_session_streams_faster_than_real_time_with_labels_and_feedback(
        service, client, library_id):
    e = synthetic.extraction(11, seed=41, duration_s=10.0)
    called, threads = [], set()

    def on_event(event):
        threads.add(threading.current_thread().name)
        called.append((time.monotonic(), event))

    with StudentSession(client, library_id=library_id, tooth=11, student="sdk-student",
                        on_event=on_event, lookahead_s=1.0) as live:
        assert live.endpoint == service.endpoint and live.created.samples_key.endswith(
            f"{live.id}/samples")
        # One sample on its own, then rows; seq counts on from 0 either way.
        assert live.send(e.t[0], e.position[0], e.quaternion[0], e.force[0],
                         e.torque[0]) == range(0, 1)
        stream(live, e, 1, len(e.t), speed=5.0)
        assert live.sent == len(e.t)
        # Right after the last send: end() lets the rows still in flight arrive first.
        ending = time.monotonic()
        final = live.end()
        iterated = list(live.events(timeout=5))
    # Labels and feedback came while the session ran, before it ended.
    assert any(ev["type"] == "segment" and at < ending for at, ev in called)
    assert any(ev["type"] == "feedback" and at < ending for at, ev in called)
    assert final.state == "ended" and final.last_seq == len(e.t) - 1
    assert final.counts.stored == len(e.t) and final.counts.duplicates == 0
    segments = [ev for ev in live.received if ev["type"] == "segment"]
    assert [ev["segment"] for ev in segments] == list(range(windows_of(e.t)))
    assert [ev["cluster"] for ev in segments] == final.labels["segment_labels"]
    assert live.received[-1]["type"] == "ended"
    # The iterator gave every event once, in order, feedback included, ending with ended.
    assert iterated[-1]["type"] == "ended"
    assert [ev for ev in iterated if ev["type"] != "feedback"] == live.received
    assert live.feedback["type"] == "feedback" and live.feedback["group"] == "incisor"
    assert [ev for _, ev in called if ev["type"] != "feedback"] == live.received
    assert all(name.startswith("mdssb-session-") for name in threads), threads
    with pytest.raises(Conflict):
        client.end_session(live.id)
    with pytest.raises(RuntimeError, match="ended"):
        live.send(e.t[0], e.position[0], e.quaternion[0], e.force[0], e.torque[0])


@pytest.mark.timeout(180)
def test_resume_after_a_restart_resends_what_was_not_stored(service, client, library_id):
    e = synthetic.extraction(36, seed=43, duration_s=10.0)
    n = len(e.t)
    live = StudentSession(client, library_id=library_id, tooth=36, student="sdk-resume")
    live.start()
    try:
        stream(live, e, 0, 600)
        wait_until(lambda: live.state().last_seq == 599, "the first rows stored", timeout=30)
        time.sleep(1.2)  # a storage pass (once a second) has run since
        stream(live, e, 600, 650)  # maybe stored before the kill, maybe not
        service.stop()
        stream(live, e, 650, 700)  # lost: nobody listens
        service.start()
        resent = live.resume(timeout=60)
        assert 50 < resent <= 100, resent  # from last_seq + 1 (599..649) up to 699
        stream(live, e, 700, n)
        wait_until(lambda: live.state().counts.stored == n, "every row stored", timeout=30)
        final = live.end()
    finally:
        live.close()
    assert final.counts.stored == n and final.last_seq == n - 1
    assert final.counts.segments == windows_of(e.t)
    promoted = client.promote_session(live.id, successful=True)
    assert promoted.n_samples == n and promoted.operator == "sdk-resume"
    samples = client.samples(promoted.id)
    np.testing.assert_array_equal(samples.t, e.t)  # each row once, in order
    np.testing.assert_array_equal(samples.force, e.force)


@pytest.mark.timeout(120)
def test_a_start_that_could_not_connect_is_retried_and_loses_nothing(client, library_id):
    e = synthetic.extraction(21, seed=44, duration_s=6.0)
    right = client.live().endpoints[0]
    live = StudentSession(client, library_id=library_id, tooth=21, student="sdk-retry",
                          endpoint=f"tcp/127.0.0.1:{free_port()}")  # nobody listens there
    try:
        with pytest.raises(ConnectionFailed):
            live.start(timeout=1.0)
        stream(live, e, 0, 300)  # kept while there is no connection
        live.endpoint = right
        live.start()
        stream(live, e, 300, len(e.t))
        final = live.end()
    finally:
        live.close()
    assert final.counts.stored == len(e.t) and final.counts.duplicates == 0


@pytest.mark.timeout(120)
def test_a_session_can_be_ended_from_its_own_event_callback(client, library_id):
    e = synthetic.extraction(11, seed=45, duration_s=6.0)
    done, sent = {}, threading.Event()

    def on_event(event):
        if event["type"] == "segment" and "state" not in done:
            sent.wait(30)  # every row is out: ending cannot cut the stream short
            started = time.monotonic()
            done["state"] = live.end(timeout=30.0)
            done["took"] = time.monotonic() - started

    live = StudentSession(client, library_id=library_id, tooth=11, student="sdk-self-end",
                          on_event=on_event)
    try:
        live.start()
        stream(live, e, 0, len(e.t))
        sent.set()
        wait_until(lambda: "state" in done, "the callback ended the session", timeout=60)
    finally:
        live.close()
    assert done["state"].state == "ended"
    # It did not sit out its 30 s waiting for an event only its own thread delivers.
    assert done["took"] < 15.0


_LEFT_OPEN = """
import sys
from mdssb_client import Client, StudentSession

client = Client(sys.argv[1])
live = StudentSession(client, library_id=sys.argv[2], tooth=11, student="left-open")
live.start()
live.send(0.0, [0, 0, 0], [1, 0, 0, 0], [0, 0, 0], [0, 0, 0])
print(live.id, flush=True)
"""


@pytest.mark.timeout(60)
def test_a_session_never_closed_does_not_keep_the_process_alive(service, library_id):
    done = subprocess.run([sys.executable, "-c", _LEFT_OPEN, service.url, library_id],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.strip()) == 32
