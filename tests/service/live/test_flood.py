"""A hostile peer cannot slow a legitimate session: the real service with tokens, a real
time rig and an attacker in processes of their own on loopback (docs/live.md, "How it
runs"; the figures are benchmarks/bench_live.py --flood)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from support import expert_library_over_http, kill_all, start_service

from service.live.transport import free_port

# Labels timed against real time: run alone, after the others (Makefile, test).
pytestmark = pytest.mark.alone

HERE = Path(__file__).parents[1]
LOOKAHEAD_S = 1.0
#: As in test_live_e2e: allowed on top of the look-ahead on this shared 2-core machine.
DELAY_MARGIN_S = 0.35
#: How long the rig streams, in real time. The flood is a burst of well under a second,
#: 3 s after the attacker connects (about 2 s into the stream); what a stalled peer can
#: do to the session's link takes up to Zenoh's 5 s `wait_before_close` after it, so 15 s
#: of stream take in the flood and all of that twice over.
DURATION_S = 15
#: The attacker stays connected (its subscriber stalled) this long: past the end of the
#: stream and the rig's linger (both processes take a few seconds to start).
HOLD_S = DURATION_S + 6
TOKENS = "admin:flood-admin"
AUTH = {"Authorization": "Bearer flood-admin"}


@pytest.mark.timeout(300)
def test_a_stalled_subscriber_and_a_flood_leave_a_session_on_time_and_whole(tmp_path):
    port, zenoh_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    with open(tmp_path / "service.log", "w") as log:
        service = start_service(tmp_path, port, workers=1, zenoh_port=zenoh_port, log=log,
                                tokens=TOKENS)
    try:
        base = f"http://127.0.0.1:{port}"
        with httpx.Client(base_url=base, headers=AUTH, timeout=60) as api:
            library_id = expert_library_over_http(api, n=12, seed=5)
            session = api.post("/v1/sessions", json={
                "library_id": library_id, "tooth": 11, "student": "student-flood",
                "lookahead_s": LOOKAHEAD_S}).json()
            # 400 x 256 KiB, half of it on the session's own key, from a peer whose
            # subscription to mdssb/** is never read, while the rig streams in real time.
            attacker = subprocess.Popen(
                [sys.executable, str(HERE / "attacker.py"), "--endpoint", endpoint,
                 "--session", session["id"], "--messages", "400", "--size", "262144",
                 "--after", "3", "--hold", str(HOLD_S)], stdout=subprocess.PIPE, text=True)
            out = tmp_path / "rig.json"
            subprocess.run(
                [sys.executable, str(HERE / "rig.py"), "--endpoint", endpoint,
                 "--session", session["id"], f"--token={session['token']}", "--tooth", "11",
                 "--seed", "41", "--duration", str(DURATION_S), "--speed", "1", "--batch", "5",
                 "--linger", "2", "--out", str(out), "--bearer", "flood-admin",
                 "--end-url", f"{base}/v1/sessions/{session['id']}/end"],
                check=True, timeout=200)
            # The stalled subscriber was there for the whole of the stream and its labels.
            stalled_throughout = attacker.poll() is None
            attack = json.loads(attacker.communicate(timeout=60)[0])
            state = api.get(f"/v1/sessions/{session['id']}").json()
            live = api.get("/v1/live").json()["stats"]
    finally:
        kill_all(service)
    result = json.loads(out.read_text())[session["id"]]
    assert stalled_throughout, "the attacker left before the rig was done"
    assert attack["messages"] == 400
    t, sent = np.asarray(result["t"]), np.asarray(result["sent"])
    assert state["counts"]["stored"] == len(t) and state["counts"]["gaps"] == 0
    # Whatever of the flood reached the session's key was refused, unread; Zenoh itself
    # drops part of a flood on its way (measured in benchmarks/bench_live.py --flood).
    assert 0 < state["counts"]["rejected"] == live["unsealed_messages"] <= 200, live
    assert live["unknown_session_messages"] <= 200
    segments = [(arrived, e) for arrived, e in result["labels"] if e["type"] == "segment"]
    n_windows = (int(np.floor((t[-1] - t[0]) * 100 + 1e-9)) + 1) // 100  # whole windows
    assert [e["segment"] for _, e in segments] == list(range(n_windows))
    delays = [arrived - sent[int(np.searchsorted(t, e["t_end"] - 1e-9)) - 1]
              for arrived, e in segments[:-2]]  # the last two are labelled at the end
    assert max(delays) <= LOOKAHEAD_S + DELAY_MARGIN_S, sorted(delays)[-5:]


def test_publishing_only_queues_and_drops_what_no_thread_sends(tmp_path, monkeypatch):
    from service.live import transport as module
    from service.live.timing import Busy
    from service.settings import Settings

    monkeypatch.setattr(module, "OUTBOX_CAPACITY", 10)
    transport = module.Transport(Settings(data_dir=tmp_path,
                                          zenoh_listen=f"tcp/127.0.0.1:{free_port()}"), Busy())
    transport.open()
    try:
        # No send thread runs: the queue fills, and publishing still returns at once.
        for i in range(25):
            transport.publish("s", "labels", [{"type": "segment", "segment": i}])
        assert transport.dropped == 15
    finally:
        transport.close()
