"""kill -9 of the whole service while jobs are queued and running, then a restart."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest

from mdssb import synthetic


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(data_dir, port) -> subprocess.Popen:
    # A session of its own, so one killpg reaches the service and its job processes.
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port",
         str(port), "--data-dir", str(data_dir), "--workers", "2", "--log-level", "warning"],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "MDSSB_TOKENS": ""},
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                return process
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    raise AssertionError("the service did not become ready")


def kill_all(process: subprocess.Popen) -> None:
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=10)


@pytest.mark.timeout(300)
def test_sigkill_with_jobs_running_then_restart_finishes_every_job_once(tmp_path):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    service = start(tmp_path, port)
    try:
        uploads = [e.to_dict() for e in synthetic.library(6, seed=21)]
        ids = [httpx.post(f"{base}/v1/extractions", json=b, timeout=30).json()["id"]
               for b in uploads]
        jobs = [httpx.post(f"{base}/v1/jobs", json={"params": {"n_bootstrap": 10}},
                           timeout=30).json()["id"] for _ in range(4)]
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            states = [httpx.get(f"{base}/v1/jobs/{j}").json()["status"] for j in jobs]
            if "running" in states:
                break
            time.sleep(0.1)
        assert "running" in states and "queued" in states, states
    finally:
        kill_all(service)

    service = start(tmp_path, port)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            done = [httpx.get(f"{base}/v1/jobs/{j}").json() for j in jobs]
            if all(j["status"] in ("succeeded", "failed", "cancelled") for j in done):
                break
            time.sleep(0.5)
        assert [j["status"] for j in done] == ["succeeded"] * 4, done
        assert any(j["attempts"] >= 2 for j in done)  # a job was running at the kill
        libraries = httpx.get(f"{base}/v1/libraries").json()
        assert libraries["total"] == 4
        assert sorted(item["job_id"] for item in libraries["items"]) == sorted(jobs)
        assert sorted(j["library_id"] for j in done) == sorted(
            item["id"] for item in libraries["items"])
        stored = httpx.get(f"{base}/v1/extractions").json()
        assert sorted(item["id"] for item in stored["items"]) == sorted(ids)
    finally:
        kill_all(service)
