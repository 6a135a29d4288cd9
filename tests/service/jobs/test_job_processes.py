"""The job pool's processes: spares started ahead of jobs, and what ends them.

A dispatcher keeps one spare (a spawned process that has done its imports) per free
slot. These tests drive a `ProcessDispatcher` of their own on the module's database; the app
of the `client` fixture runs no dispatcher (workers=0), so it cannot take their jobs.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support import add_job_row, job_row, wait_until

from mdssb import synthetic
from service.jobs.process import ProcessDispatcher
from service.store import queries
from service.store.engine import transaction
from service.store.models import Extraction, Job, Library

SHORT, LONG = "processes-short", "processes-long"
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def uploads(client):
    """Ids of short extractions (quick jobs) and of long ones (a job to cancel)."""
    ids = {SHORT: [], LONG: []}
    recordings = [(SHORT, e) for e in synthetic.library(3, seed=41)] + [
        (LONG, synthetic.extraction(e.tooth, seed=i, duration_s=60.0))
        for i, e in enumerate(synthetic.library(6, seed=42))]
    for operator, e in recordings:
        body = e.to_dict()
        body["operator"] = operator
        r = client.post("/v1/extractions", content=json.dumps(body),
                        headers={"content-type": "application/json"})
        assert r.status_code == 201, r.text
        ids[operator].append(r.json()["id"])
    return ids


@pytest.fixture
def dispatcher(database_url, client):
    # `client` has migrated the database.
    pool = ProcessDispatcher(database_url, slots=2, max_attempts=2)
    yield pool
    pool.stop()


def submit(client, operator: str, **params) -> str:
    return add_job_row(client, {"n_bootstrap": 0, **params}, {"operator": operator})


def libraries_of(client, job_id: str) -> int:
    with transaction(client.app.state.sessions, read_only=True) as session:
        return session.query(Library).filter_by(job_id=job_id).count()


def finished(client, job_id: str) -> Job | None:
    job = job_row(client, job_id)
    return job if job.status in ("succeeded", "failed", "cancelled") else None


def full_pool(pool: ProcessDispatcher):
    """The spares, once every free slot has a live one."""
    spares = [s.process for s in pool.spares if s.process.is_alive()]
    return spares if len(spares) == pool.slots - len(pool.running) else None


def test_every_free_slot_has_a_spare_and_stop_ends_them(dispatcher):
    dispatcher.replenish()
    processes = [s.process for s in dispatcher.spares]
    assert len(processes) == 2 and all(p.is_alive() for p in processes)
    dispatcher.replenish()  # already full: nothing more is started
    assert [s.process for s in dispatcher.spares] == processes
    dispatcher.stop()
    assert dispatcher.spares == []
    assert all(not p.is_alive() and p.exitcode is not None for p in processes)


def test_a_spare_exits_cleanly_when_its_pipe_closes(dispatcher):
    # The kernel closes the pipe when the dispatcher dies; closing it here is the same
    # end of file for the spare.
    dispatcher.replenish()
    spare = dispatcher.spares.pop(0)
    spare.assignments.close()
    spare.process.join(timeout=120)
    assert spare.process.exitcode == 0


def test_a_job_runs_once_in_a_process_started_before_it(client, uploads, dispatcher):
    dispatcher.start()
    before = wait_until(lambda: full_pool(dispatcher), "two spares")
    job_id = submit(client, SHORT)
    done = wait_until(lambda: finished(client, job_id), "the job finishes")
    assert done.status == "succeeded" and done.attempts == 1, done.error
    assert libraries_of(client, job_id) == 1
    # One of the spares ran the job and exited; the other still waits, and the slot
    # the job freed has a new spare.
    wait_until(lambda: job_id not in dispatcher.running, "the job's process is reaped")
    ran = [p for p in before if not p.is_alive()]
    assert len(ran) == 1 and ran[0].exitcode == 0
    after = wait_until(lambda: full_pool(dispatcher), "the pool is full again")
    assert [p for p in before if p.is_alive()][0] in after and ran[0] not in after


def test_cancel_ends_the_jobs_process_and_a_new_spare_takes_its_slot(client, uploads,
                                                                     dispatcher):
    dispatcher.start()
    job_id = submit(client, LONG, n_bootstrap=200)
    wait_until(lambda: job_id in dispatcher.running, "the job runs")
    process, _ = dispatcher.running[job_id]
    r = client.post(f"/v1/jobs/{job_id}/cancel")
    assert r.status_code == 200, r.text
    assert wait_until(lambda: finished(client, job_id), "the cancel").status == "cancelled"
    assert not process.is_alive()
    spares = wait_until(lambda: full_pool(dispatcher), "two spares again")
    assert process not in spares and job_id not in dispatcher.running
    assert libraries_of(client, job_id) == 0


def test_a_spare_lost_before_its_job_costs_the_job_no_attempt(client, uploads, dispatcher):
    dispatcher.start()
    lost = wait_until(lambda: full_pool(dispatcher), "two spares")
    for process in lost:
        os.kill(process.pid, signal.SIGKILL)
    # Watched through /proc: waiting on them here would race the dispatcher's own wait.
    wait_until(lambda: all(_gone(p.pid) for p in lost), "the spares are dead")
    job_id = submit(client, SHORT)
    done = wait_until(lambda: finished(client, job_id), "the job finishes")
    assert done.status == "succeeded" and done.attempts == 1, done.error
    assert libraries_of(client, job_id) == 1


def _children(pid: int) -> list[int]:
    """Live child processes of ``pid`` started by multiprocessing's spawn."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                # The command name may hold spaces: the fields follow its ")".
                state, ppid = f.read().rpartition(")")[2].split()[:2]
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                command = f.read()
        except OSError:
            continue
        if int(ppid) == pid and state != "Z" and b"spawn_main" in command:
            found.append(int(entry))
    return found


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] == "Z"
    except OSError:
        return True


def test_spares_exit_when_their_dispatcher_is_killed(database_url, client, tmp_path):
    worker = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "worker", "--database-url", database_url,
         "--data-dir", str(tmp_path), "--workers", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    spares = []
    try:
        spares = wait_until(lambda: (found := _children(worker.pid)) and len(found) == 2
                            and found, "the worker's two spares")
        os.kill(worker.pid, signal.SIGKILL)
        worker.wait(timeout=30)
        wait_until(lambda: all(_gone(pid) for pid in spares), "the spares exit")
    finally:
        for pid in [worker.pid, *spares]:
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
        worker.wait(timeout=30)


def test_a_process_that_never_stops_its_dispatcher_still_exits(tmp_path):
    # Interpreter exit joins every non-daemon child: spares must not keep it waiting.
    script = (f"from service.jobs.process import ProcessDispatcher\n"
              f"pool = ProcessDispatcher('sqlite:///{tmp_path / 'unused.db'}', slots=2)\n"
              f"pool.replenish()\n"
              f"print(*[s.process.pid for s in pool.spares], flush=True)\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    spares = [int(pid) for pid in run.stdout.split()]
    assert len(spares) == 2
    wait_until(lambda: all(_gone(pid) for pid in spares), "the spares exit")


def test_recordings_come_in_the_order_asked_and_skip_unknown_ids(client, uploads):
    ids = uploads[SHORT] + uploads[LONG]
    random.Random(7).shuffle(ids)
    asked = ids[:3] + ["no-such-extraction"] + ids[3:]
    with transaction(client.app.state.sessions, read_only=True) as session:
        got = queries.recordings(session, asked, batch=2)
        assert [ident for ident, _, _, _ in got] == ids
        for ident, group, _, arrays in got:
            assert group == session.get(Extraction, ident).group
            stored = queries.extraction_samples(session, ident)
            assert arrays.keys() == stored.keys()
            for name, values in arrays.items():
                np.testing.assert_array_equal(values, stored[name])
