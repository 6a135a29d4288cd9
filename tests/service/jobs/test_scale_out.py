"""More than one process on one database: concurrent migrations, two mdssb workers."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select
from support import fresh_postgres_database, wait_until

from mdssb import synthetic
from service.store import migrate
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.models import Job, Library

#: Jobs the two workers share: twice their slots, so that they race for claims twice.
JOBS = 4


def test_two_processes_migrating_at_once_both_succeed(database_url, tmp_path):
    command = [sys.executable, "-m", "service.cli", "migrate", "--database-url", database_url,
               "--data-dir", str(tmp_path)]
    runs = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            for _ in range(2)]
    outputs = [r.communicate(timeout=120) for r in runs]
    # The whole of each failing process's stderr: the statement that failed is at its end.
    failures = "\n\n".join(err.decode(errors="replace")[-4000:]
                            for r, (_, err) in zip(runs, outputs, strict=True) if r.returncode)
    assert [r.returncode for r in runs] == [0, 0], failures
    assert migrate.current(database_url) is not None


def _waits_for_lock(pid: int, fd: int) -> bool:
    """Whether process ``pid`` is blocked on a lock of the file open as ``fd`` here
    (/proc/locks: a waiter's line has "->" and the file as device:inode)."""
    inode = os.fstat(fd).st_ino
    for line in Path("/proc/locks").read_text().splitlines():
        fields = line.split()
        if "->" in fields and str(pid) in fields and fields[-3].endswith(f":{inode}"):
            return True
    return False


def test_a_sqlite_migration_waits_for_the_one_in_progress(tmp_path):
    # Two processes starting on a new file raced into "database is locked" when both
    # switched it to WAL at once; the migration lock beside the file orders them.
    database = tmp_path / "fresh.db"
    with open(tmp_path / "fresh.db.migrate.lock", "a") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # another process's migration, in progress
        run = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "migrate", "--database-url",
             f"sqlite:///{database}", "--data-dir", str(tmp_path)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        # The kernel's word that it waits for this lock (not merely that it is slow to
        # start), and a while later it still does, having touched no database.
        wait_until(lambda: run.poll() is not None or _waits_for_lock(run.pid, held.fileno()),
                   "the migration to wait for the lock", timeout=60)
        time.sleep(0.5)
        assert run.poll() is None and _waits_for_lock(run.pid, held.fileno())
        assert not database.exists()
        fcntl.flock(held, fcntl.LOCK_UN)
        out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err.decode(errors="replace")
    assert migrate.current(f"sqlite:///{database}") is not None


@pytest.mark.timeout(300)
def test_two_workers_claim_every_job_exactly_once(database_url, tmp_path, client):
    # `client` (conftest) has migrated this database and serves the uploads.
    for e in synthetic.library(4, seed=31):
        body = e.to_dict()
        body["operator"] = "scale-out"
        assert client.post("/v1/extractions", json=body).status_code == 201
    sessions = make_sessionmaker(make_engine(database_url))
    with transaction(sessions) as session:
        # Two rounds of both workers racing for the queue's jobs, one slot each.
        jobs = [Job(params={"n_bootstrap": 0}, filter={"operator": "scale-out"})
                for _ in range(JOBS)]
        session.add_all(jobs)
        session.flush()
        ids = [j.id for j in jobs]
    workers = [subprocess.Popen(
        [sys.executable, "-m", "service.cli", "worker", "--database-url", database_url,
         "--data-dir", str(tmp_path), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(2)]
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            with transaction(sessions) as session:
                states = session.scalars(select(Job.status).where(Job.id.in_(ids))).all()
            if all(s == "succeeded" for s in states):
                break
            time.sleep(0.2)
    finally:
        for w in workers:
            w.terminate()
        for w in workers:
            w.wait(timeout=30)
    with transaction(sessions) as session:
        rows = session.scalars(select(Job).where(Job.id.in_(ids))).all()
        assert [r.status for r in rows] == ["succeeded"] * JOBS, [(r.status, r.error)
                                                                  for r in rows]
        assert all(r.attempts == 1 for r in rows)
        libraries = session.scalar(select(func.count()).select_from(Library).where(
            Library.job_id.in_(ids)))
        assert libraries == JOBS
        # Both workers took part (their names differ by process id).
        assert len({r.claim.split(":")[1] for r in rows}) == 2


def test_a_worker_with_no_job_slot_is_refused(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "service.cli", "worker", "--database-url",
         f"sqlite:///{tmp_path / 'w.db'}", "--data-dir", str(tmp_path), "--workers", "0"],
        capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "at least 1 job slot" in out.stderr


def test_a_worker_does_not_print_the_database_password(tmp_path):
    with fresh_postgres_database(password="s3cret") as url:
        worker = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "worker", "--database-url", url,
             "--data-dir", str(tmp_path), "--workers", "1"], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True)
        try:
            line = worker.stdout.readline()
        finally:
            worker.terminate()
            worker.communicate(timeout=60)
    assert "slots (process) on postgresql+psycopg://postgres:***@" in line, line
    assert "s3cret" not in line
