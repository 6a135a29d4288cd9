"""kill -9 of the whole service while jobs are queued and running, then a restart."""

from __future__ import annotations

import time

import httpx
import pytest
from support import kill_all, start_service

from mdssb import synthetic
from service.live.transport import free_port


@pytest.mark.timeout(300)
def test_sigkill_with_jobs_running_then_restart_finishes_every_job_once(tmp_path):
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    service = start_service(tmp_path, port)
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

    service = start_service(tmp_path, port)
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
