"""Helpers the API tests share: a library stored as a finished job would store it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager

import httpx
import psycopg

from mdssb import synthetic
from service.jobs.compute import build_library
from service.jobs.params import JobFilter, JobParams
from service.store import models, queries
from service.store.engine import transaction


def upload(client, text: str, headers: dict | None = None) -> dict:
    r = client.post("/v1/extractions", content=text,
                    headers={"content-type": "application/json", **(headers or {})})
    assert r.status_code == 201, r.text
    return r.json()


def add_job_row(client, params: dict, filter: dict, **fields) -> str:
    """A job row written straight to the table (no API, no dispatcher wake-up)."""
    with transaction(client.app.state.sessions) as session:
        job = models.Job(params=params, filter=filter, **fields)
        session.add(job)
        session.flush()
        return job.id


def job_row(client, job_id: str) -> models.Job:
    with transaction(client.app.state.sessions, read_only=True) as session:
        return session.get(models.Job, job_id)


def insert_library(client, fields: dict, params: JobParams, filter: dict) -> str:
    """Store a library and its succeeded job; the id of the library."""
    with transaction(client.app.state.sessions) as session:
        job = models.Job(status="succeeded", progress=1.0, params=params.model_dump(),
                         filter=filter, attempts=1)
        session.add(job)
        session.flush()
        row = models.Library(job_id=job.id, **fields)
        session.add(row)
        session.flush()
        job.library_id = row.id
        return row.id


#: The libraries built so far, by (n, seed, parameters): one of the same extractions and
#: parameters is the same whatever the database (the fit is deterministic), but for the
#: ids of the extractions it was fitted on.
_BUILT: dict[tuple, dict] = {}


def expert_library(client, n: int = 24, seed: int = 3, headers: dict | None = None,
                   **params) -> str:
    """Upload ``n`` synthetic expert extractions and store a library of them (fitted once
    per test process for each ``n``, ``seed`` and ``params``)."""
    ids = [upload(client, json.dumps(e.to_dict()), headers)["id"]
           for e in synthetic.library(n, seed=seed)]
    params, filter = JobParams(n_bootstrap=0, **params), JobFilter(ids=ids).model_dump()
    key = (n, seed, params.model_dump_json())
    if key not in _BUILT:
        with transaction(client.app.state.sessions) as session:
            _BUILT[key] = build_library(queries.recordings(session, ids), params)
    fields = {**_BUILT[key], "extraction_ids": ids}
    return insert_library(client, fields, params, filter)


PG_ADMIN = "host=127.0.0.1 port=5432 user=postgres dbname=postgres"


@contextmanager
def fresh_postgres_database(prefix: str = "mdssb_test", password: str = ""):
    """A new database on the machine's PostgreSQL, its SQLAlchemy URL, dropped after.

    The server trusts loopback, so a ``password`` is accepted and never checked.
    """
    name = f"{prefix}_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres{password and ':' + password}@127.0.0.1:5432/{name}"
    finally:
        with psycopg.connect(PG_ADMIN, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def expert_library_over_http(client: httpx.Client, n: int = 12, seed: int = 5) -> str:
    """Upload ``n`` synthetic expert extractions to a running service and build a
    library of them with a real job; its id."""
    ids = [client.post("/v1/extractions", json=e.to_dict()).json()["id"]
           for e in synthetic.library(n, seed=seed)]
    job = client.post("/v1/jobs", json={"params": {"n_bootstrap": 0},
                                        "filter": {"ids": ids}}).json()
    state = wait_until(lambda: (lambda s: s if s["status"] in ("succeeded", "failed")
                                else None)(client.get(f"/v1/jobs/{job['id']}").json()),
                       "the library job", timeout=180)
    assert state["status"] == "succeeded", state["error"]
    return state["library_id"]


def start_service(data_dir, port: int, *, workers: int = 2, zenoh_port: int | None = None,
                  database_url: str | None = None, log=None,
                  args: tuple[str, ...] = (), tokens: str = "") -> subprocess.Popen:
    """`mdssb serve` in a process group of its own, once /readyz answers 200.

    ``args`` are further `mdssb serve` flags; ``tokens`` its ``MDSSB_TOKENS``.
    """
    command = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1",
               "--port", str(port), "--data-dir", str(data_dir), "--workers", str(workers),
               "--log-level", "warning"]
    if zenoh_port is not None:
        command += ["--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"]
    if database_url is not None:
        command += ["--database-url", database_url]
    command += list(args)
    # A session of its own, so one killpg reaches the service and its job processes.
    process = subprocess.Popen(command, start_new_session=True,
                               stdout=log or subprocess.DEVNULL, stderr=log or subprocess.DEVNULL,
                               env={**os.environ, "MDSSB_TOKENS": tokens})
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                return process
        except httpx.HTTPError:
            pass
        if process.poll() is not None:
            break
        time.sleep(0.2)
    process.kill()
    raise AssertionError("the service did not become ready")


def send_rows(live, e, lo: int, hi: int) -> None:
    """Rows ``lo`` to ``hi`` of extraction ``e`` through the SDK's ``live`` session, ten
    a message, unpaced."""
    from service.tools.rig import paced

    for a, b in paced(e.t[lo:hi], 10, 0.0):
        a, b = lo + a, lo + b
        live.send(e.t[a:b], e.position[a:b], e.quaternion[a:b], e.force[a:b], e.torque[a:b])


def kill_all(process: subprocess.Popen) -> None:
    """SIGKILL the service and everything it started."""
    os.killpg(process.pid, signal.SIGKILL)
    process.wait(timeout=10)


def wait_until(condition, what: str = "the condition", timeout: float = 120.0):
    """Poll ``condition`` until it returns something true; that value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout} s: {what}")
