"""Live sessions end to end: the real service and rig processes on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import httpx
import numpy as np
import pytest
from ros_bags import recording_bag
from support import kill_all, start_service

from mdssb import synthetic
from service.ingest.rosbag_reader import read_bag
from service.live.transport import free_port
from service.tools.rig import Rig, rows_of

# Labels timed against real time: run alone, after the others (Makefile, test).
pytestmark = pytest.mark.alone

RIG = Path(__file__).parents[1] / "rig.py"
LOOKAHEAD_S = 1.0
#: Allowed on top of the look-ahead on this shared 2-core machine (the benchmark
#: measures the real figure).
DELAY_MARGIN_S = 0.35


class Service:
    def __init__(self, folder: Path):
        self.folder, self.port, self.zenoh_port = folder, free_port(), free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.process = None

    def start(self):
        # The service's own log, kept for when a test fails.
        with open(self.folder / "service.log", "a") as log:
            self.process = start_service(self.folder, self.port, workers=1,
                                         zenoh_port=self.zenoh_port, log=log)

    def get(self, path, **kw):
        return httpx.get(self.base + path, timeout=60, **kw)

    def post(self, path, **kw):
        return httpx.post(self.base + path, timeout=60, **kw)


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    s = Service(tmp_path_factory.mktemp("live"))
    s.start()
    try:
        ids = [s.post("/v1/extractions", json=e.to_dict()).json()["id"]
               for e in synthetic.library(24, seed=3)]
        job = s.post("/v1/jobs", json={"params": {"n_bootstrap": 0},
                                       "filter": {"ids": ids}}).json()
        deadline = time.monotonic() + 120
        while (state := s.get(f"/v1/jobs/{job['id']}").json())["status"] != "succeeded":
            assert state["status"] in ("queued", "running") and time.monotonic() < deadline
            time.sleep(0.2)
        s.library_id = state["library_id"]
        yield s
    finally:
        kill_all(s.process)


def start_session(service, tooth, student="student-e2e"):
    r = service.post("/v1/sessions", json={"library_id": service.library_id, "tooth": tooth,
                                           "student": student, "lookahead_s": LOOKAHEAD_S})
    assert r.status_code == 201, r.text
    return r.json()


def run_rig(service, sessions, tmp_path, *, tooth, seed, duration, speed, batch=5, ros=None):
    out = tmp_path / f"rig-{seed}.json"
    command = [sys.executable, str(RIG), "--endpoint", service.endpoint, "--tooth", str(tooth),
               "--seed", str(seed), "--duration", str(duration), "--speed", str(speed),
               "--batch", str(batch), "--out", str(out), "--linger", "2"]
    if ros is not None:
        command += ["--ros", f"{ros['pose_key']},{ros['wrench_key']}"]
    for s in sessions:
        command += ["--session", s["id"], "--end-url", f"{service.base}/v1/sessions/{s['id']}/end"]
    subprocess.run(command, check=True, timeout=duration / max(speed, 1) + 120)
    return json.loads(out.read_text())


def label_delays(segments, t, sent):
    """Per labelled window, from its last sample leaving the rig to its label arriving;
    the last windows, labelled at the end without a look-ahead, are left out."""
    t, sent = np.asarray(t), np.asarray(sent)
    delays = []
    for arrived, e in segments:
        last = int(np.searchsorted(t, e["t_end"] - 1e-9)) - 1
        # The sample that completes the look-ahead (the labeller's own rule).
        trigger = int(np.searchsorted(t, e["t_end"] - 0.01 + LOOKAHEAD_S - 1e-9))
        if trigger < len(t):
            assert arrived >= sent[trigger], "a label came before its look-ahead was sent"
            delays.append(arrived - sent[last])
    return delays


def windows_of(t, l_seg=100, fs=100.0) -> int:
    return (int(np.floor((t[-1] - t[0]) * fs + 1e-9)) + 1) // l_seg


def check_session(service, session, result, t):
    """Every window labelled once, every sample stored once, live agrees with batch."""
    segments = [(arrived, e) for arrived, e in result["labels"] if e["type"] == "segment"]
    n_windows = windows_of(t)
    assert [e["segment"] for _, e in segments] == list(range(n_windows))
    assert result["feedback"], "no feedback arrived"
    state = service.get(f"/v1/sessions/{session['id']}").json()
    assert state["state"] == "ended" and state["counts"]["stored"] == len(t)
    assert state["counts"]["duplicates"] == 0 and state["counts"]["gaps"] == 0
    promoted = service.post(f"/v1/sessions/{session['id']}/promote", json={"successful": True})
    assert promoted.status_code == 201 and promoted.json()["n_samples"] == len(t)
    batch = service.get(f"/v1/libraries/{service.library_id}/extractions/"
                        f"{promoted.json()['id']}/labels").json()["segment_labels"]
    live = [e["cluster"] for _, e in segments]
    assert np.mean(np.asarray(live) == np.asarray(batch[:len(live)])) >= 0.95
    return segments


@pytest.mark.timeout(300)
def test_a_real_time_rig_gets_every_window_labelled_within_the_lookahead(service, tmp_path):
    session = start_session(service, tooth=11)
    result = run_rig(service, [session], tmp_path, tooth=11, seed=31, duration=15.0,
                     speed=1.0)[session["id"]]
    segments = check_session(service, session, result, result["t"])
    delays = label_delays(segments, result["t"], result["sent"])
    assert len(delays) >= 10
    assert max(delays) <= LOOKAHEAD_S + DELAY_MARGIN_S, max(delays)


@pytest.mark.timeout(300)
def test_a_rig_on_ros_2_is_labelled_in_time_and_as_its_sample_rows_are(service, tmp_path):
    """A rig process puts the CDR of its pose (100 Hz) and wrench (1 kHz) topics on their
    keys, one put each, as Zenoh's ROS 2 bridge does; the same recording as the bag
    import stores it goes to a second session as sample rows."""
    ros = {"pose_key": "rig3/lbr/state/pose", "wrench_key": "rig3/ft/wrench"}
    r = service.post("/v1/sessions", json={"library_id": service.library_id, "tooth": 11,
                                           "student": "student-ros", "ros": ros,
                                           "lookahead_s": LOOKAHEAD_S})
    assert r.status_code == 201, r.text
    fed, as_rows = r.json(), start_session(service, tooth=11)
    e = synthetic.extraction(11, seed=33, duration_s=15.0)  # what the rig process sends
    arrays = read_bag(recording_bag(tmp_path / "bag", e))
    rows = rows_of(SimpleNamespace(**arrays))
    rig = Rig(service.endpoint)
    try:
        rig.publisher(as_rows["id"])
        streamed = threading.Thread(target=rig.stream, args=(as_rows["id"], rows, 5, 1.0))
        streamed.start()
        result = run_rig(service, [fed], tmp_path, tooth=11, seed=33, duration=15.0,
                         speed=1.0, ros=ros)[fed["id"]]
        streamed.join()
        ended = service.post(f"/v1/sessions/{as_rows['id']}/end")
        assert ended.status_code == 200
        batch = ended.json()["labels"]["segment_labels"]
    finally:
        rig.close()
    segments = check_session(service, fed, result, arrays["t"])
    live = [e["cluster"] for _, e in segments]
    assert len(live) == len(batch) >= 14
    assert np.mean(np.asarray(live) == np.asarray(batch)) >= 0.99
    delays = label_delays(segments, result["t"], result["sent"])
    assert len(delays) >= 10 and max(delays) <= LOOKAHEAD_S + DELAY_MARGIN_S, delays
    extraction = service.get(f"/v1/sessions/{fed['id']}").json()["extraction_id"]
    samples = service.get(f"/v1/extractions/{extraction}/samples").json()
    for name, values in arrays.items():  # what the bag import stores, bit for bit
        assert np.array_equal(np.asarray(samples[name]), values), name


@pytest.mark.timeout(300)
def test_three_sessions_faster_than_real_time_from_one_rig(service, tmp_path):
    sessions = [start_session(service, tooth=16) for _ in range(3)]
    results = run_rig(service, sessions, tmp_path, tooth=16, seed=32, duration=20.0,
                      speed=10.0, batch=20)
    for session in sessions:
        result = results[session["id"]]
        check_session(service, session, result, result["t"])


@pytest.mark.timeout(300)
def test_a_restart_mid_session_then_a_resend_gives_a_complete_recording(service):
    session = start_session(service, tooth=36)
    e = synthetic.extraction(36, seed=33, duration_s=12.0)
    rows = rows_of(e)
    rig = Rig(service.endpoint)
    try:
        rig.stream(session["id"], rows[:700], batch=10, speed=0)
        deadline = time.monotonic() + 30
        while service.get(f"/v1/sessions/{session['id']}").json()["last_seq"] != 699:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(1.5)  # a storage pass (once a second) has run since
        rig.stream(session["id"], rows[700:750], batch=10, speed=0)  # may not be stored
        kill_all(service.process)
        rig.stream(session["id"], rows[750:800], batch=10, speed=0)  # lost: nobody listens
        service.start()
        state = service.get(f"/v1/sessions/{session['id']}").json()
        assert state["state"] == "active" and 699 <= state["last_seq"] < 750
        # The rig's client session reconnects by itself, and the rig goes on where it
        # was before it notices the restart: those rows wait for the hole before them.
        deadline = time.monotonic() + 30
        while not rig.publisher(session["id"]).matching_status.matching:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        rig.stream(session["id"], rows[800:900], batch=10, speed=0)
        deadline = time.monotonic() + 30
        while (state := service.get(f"/v1/sessions/{session['id']}").json())["last_seq"] != 899:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert 699 < state["resume_from"] <= 750  # the first row it has not got in order
        resend = rows[state["resume_from"]:]
        rig.stream(session["id"], resend, batch=10, speed=0)
        deadline = time.monotonic() + 30
        while service.get(f"/v1/sessions/{session['id']}").json()["counts"]["stored"] < len(rows):
            assert time.monotonic() < deadline
            time.sleep(0.1)
        out = service.post(f"/v1/sessions/{session['id']}/end").json()
    finally:
        rig.close()
    assert out["counts"]["stored"] == len(rows) and out["last_seq"] == len(rows) - 1
    assert out["counts"]["segments"] == windows_of(e.t)
    assert out["counts"]["gaps"] == 0 and out["counts"]["missing"] == 0
    promoted = service.post(f"/v1/sessions/{session['id']}/promote", json={"successful": True})
    extraction = promoted.json()
    assert extraction["n_samples"] == len(rows)
    samples = service.get(f"/v1/extractions/{extraction['id']}/samples").json()
    np.testing.assert_array_equal(samples["t"], e.t)


@pytest.mark.timeout(120)
def test_the_event_stream_follows_a_live_session(service):
    session = start_session(service, tooth=21)
    rows = rows_of(synthetic.extraction(21, seed=34, duration_s=8.0))
    rig = Rig(service.endpoint)
    rig.listen(session["id"])
    streamed = []
    try:
        with httpx.stream("GET", f"{service.base}/v1/sessions/{session['id']}/events",
                          timeout=60) as r:
            assert r.status_code == 200
            rig.stream(session["id"], rows, batch=10, speed=4.0)
            service.post(f"/v1/sessions/{session['id']}/end")
            for line in r.iter_lines():
                if line.startswith("data:"):
                    streamed.append(json.loads(line[5:]))
        assert rig.wait_for(session["id"], "ended")
        published = [e for _, e in rig.events(session["id"])]
    finally:
        rig.close()
    assert [e for e in streamed if e["type"] != "feedback"] == published
    assert any(e["type"] == "feedback" for e in streamed)


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(entry))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _sockets_on_port(pid: int, port: int) -> int:
    """How many of the process's open sockets are TCP sockets on ``port``."""
    inodes = set()
    with open("/proc/net/tcp") as f:
        for line in f.readlines()[1:]:
            fields = line.split()
            if int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(fields[9])
    held = 0
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:[") and target[8:-1] in inodes:
            held += 1
    return held


@pytest.mark.timeout(120)
def test_job_processes_hold_no_zenoh_socket(service):
    assert _sockets_on_port(service.process.pid, service.zenoh_port) >= 1  # the listener
    ids = [e["id"] for e in service.get("/v1/extractions", params={"limit": 6}).json()["items"]]
    job = service.post("/v1/jobs", json={"params": {"n_bootstrap": 50},
                                         "filter": {"ids": ids}}).json()
    seen = set()
    deadline = time.monotonic() + 60
    while service.get(f"/v1/jobs/{job['id']}").json()["status"] in ("queued", "running"):
        assert time.monotonic() < deadline
        for child in _children(service.process.pid):
            try:
                held = _sockets_on_port(child, service.zenoh_port)
            except OSError:  # it ended meanwhile
                continue
            seen.add(child)
            assert held == 0, f"job process {child} holds a Zenoh socket"
        time.sleep(0.05)
    assert seen, "no job process was seen"
