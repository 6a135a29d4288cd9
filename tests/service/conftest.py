"""Service fixtures: a real SQLite file and a real PostgreSQL database per test module."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from support import fresh_postgres_database

from service.app import create_app
from service.settings import Settings


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def database_url(request, tmp_path_factory):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path_factory.mktemp('db') / 'mdssb.db'}"
        return
    with fresh_postgres_database() as url:
        yield url


@pytest.fixture(scope="module")
def settings(database_url, tmp_path_factory):
    return Settings(database_url=database_url, data_dir=tmp_path_factory.mktemp("data"),
                    workers=0, max_body_bytes=8 * 1024 * 1024)


@pytest.fixture(scope="module")
def client(settings):
    # Without tokens the service answers requests to loopback only (the TestClient's
    # own default, Host: testserver, is refused).
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as c:
        yield c


def wait_for_job(client, job_id, states=("succeeded", "failed", "cancelled"), timeout=120):
    """Poll a job until it reaches one of ``states``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job["status"] in states:
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still {job['status']} after {timeout} s")


@pytest.fixture
def wait():
    return wait_for_job
