"""The software rig on its own: its rows, its pacing, and its keys and payloads against a
bare Zenoh router standing in for the service."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from mdssb import synthetic
from service.live.transport import free_port
from service.live.wire import decode, session_key
from service.tools.rig import Rig, paced, rows_of


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(13, seed=3, duration_s=5.0)


def test_rows_are_seq_then_the_five_arrays_in_wire_order(recording):
    e = recording
    rows = rows_of(e, first_seq=7)
    assert rows.shape == (len(e.t), 15)
    assert np.array_equal(rows[:, 0], np.arange(7, 7 + len(e.t)))
    assert np.array_equal(rows[:, 1:], np.column_stack(
        [e.t, e.position, e.quaternion, e.force, e.torque]))


def test_paced_covers_every_sample_once_in_batches():
    t = np.arange(23) / 100.0
    batches = list(paced(t, 5, 0.0))
    assert batches == [(0, 5), (5, 10), (10, 15), (15, 20), (20, 23)]


def test_paced_sends_each_batch_once_its_last_sample_is_due():
    t = np.arange(31) / 100.0  # 0.3 s of samples
    started = time.monotonic()
    released = [(hi, time.monotonic() - started) for _, hi in paced(t, 10, 2.0)]
    for hi, at in released:
        due = t[hi - 1] / 2.0
        assert due - 0.005 <= at <= due + 0.1, (hi, at, due)


@pytest.fixture
def router():
    """A Zenoh router on a free loopback port, where the service would listen."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    try:
        yield endpoint, session
    finally:
        session.close()


def test_rig_speaks_the_session_keys_and_the_wire_format(router, recording):
    endpoint, service = router
    got, lock = [], threading.Lock()

    def collect(sample):
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    subscriber = service.declare_subscriber(session_key("*", "samples"), collect)
    rig = Rig(endpoint)
    try:
        rig.listen("s1")
        rows = rows_of(recording)
        sent = rig.stream("s1", rows, batch=50, speed=0)
        assert len(sent) == len(rows)
        deadline = time.monotonic() + 10
        while sum(len(p) for _, p in got) < rows.nbytes and time.monotonic() < deadline:
            time.sleep(0.01)
        with lock:
            assert {key for key, _ in got} == {session_key("s1", "samples")}
            received = np.vstack([decode(payload).rows for _, payload in got])
        assert np.array_equal(received, rows)

        events = [{"type": "segment", "segment": 0}, {"type": "ended"}]
        service.put(session_key("s1", "labels"), json.dumps(events))
        service.put(session_key("s1", "feedback"), json.dumps({"type": "feedback"}))
        assert rig.wait_for("s1", "ended", timeout=10)
        assert [e for _, e in rig.events("s1")] == events
        deadline = time.monotonic() + 10
        while not rig.events("s1", "feedback") and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [e for _, e in rig.events("s1", "feedback")] == [{"type": "feedback"}]
    finally:
        rig.close()
        subscriber.undeclare()
