"""The store thread: every session stored once a round, a slice of them at a time."""

from __future__ import annotations

import threading

import numpy as np
from fastapi.testclient import TestClient
from support import expert_library

from service.app import create_app
from service.live import storage
from service.live.storage import STORE_SLICES, Storage
from service.live.timing import Busy
from service.live.wire import ROW_WIDTH
from service.store import queries
from service.store.engine import transaction


def test_the_slices_of_a_round_store_every_session_once(settings, tmp_path, monkeypatch):
    # The bridge's own store thread waits for good here, so every store is this test's.
    monkeypatch.setattr(storage, "STORE_S", 3600.0)
    app = create_app(settings.model_copy(update={"data_dir": tmp_path}))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        library_id = expert_library(client, n=8, seed=21)
        ids = [client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                                 "student": f"student-{k}"}).json()["id"]
               for k in range(20)]
        bridge = app.state.live
        rows = np.zeros((5, 15))
        rows[:, 0], rows[:, 1], rows[:, 5] = np.arange(5), np.arange(5) / 100, 1.0
        for session_id in ids:
            core = bridge.get(session_id)
            with core.lock:
                core.receive(rows, 0.0)

        def stored() -> set[str]:
            with transaction(app.state.sessions) as db:
                return {s for s in ids if len(queries.live_session_rows(db, s, ROW_WIDTH))}

        parts = []
        for k in range(STORE_SLICES):
            before = stored()
            bridge.storage.store((k, STORE_SLICES))
            parts.append(stored() - before)
            assert before | parts[-1] == stored()  # nothing stored twice, nothing lost
        assert set().union(*parts) == set(ids)
        assert sum(map(len, parts)) == len(ids) and max(map(len, parts)) < len(ids)
        for session_id in ids:
            assert client.post(f"/v1/sessions/{session_id}/end").json()["counts"]["stored"] == 5


def test_a_round_is_every_slice_in_turn_then_the_pass_after_it(monkeypatch):
    monkeypatch.setattr(storage, "STORE_S", 0.05)
    parts, after, stop = [], [], threading.Event()

    class Recorded(Storage):
        def store(self, part=None):
            parts.append(part)
            if len(parts) == 3 * STORE_SLICES:
                stop.set()

    runner = threading.Thread(target=Recorded(None, None, Busy()).run,
                              args=(stop, lambda: after.append(len(parts))))
    runner.start()
    runner.join(timeout=30)
    assert parts == [(k, STORE_SLICES) for k in range(STORE_SLICES)] * 3
    assert after[:2] == [STORE_SLICES, 2 * STORE_SLICES]
