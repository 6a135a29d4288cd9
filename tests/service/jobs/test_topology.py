"""docker-compose.yml's topology with real processes: PostgreSQL, `mdssb migrate` once,
two `mdssb worker` processes and `mdssb serve --workers 0`, driven through REST."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from alembic.script import ScriptDirectory
from support import fresh_postgres_database, wait_until

from mdssb import synthetic
from service.live.transport import free_port
from service.store import migrate

MDSSB = Path(sys.executable).with_name("mdssb")
#: One job for each worker's one slot: both workers must take part.
JOBS = 2


@pytest.fixture(scope="module")
def database():
    with fresh_postgres_database("mdssb_topology") as url:
        yield url


class Processes:
    """Each process in a session of its own, so one killpg also ends its job processes."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.started: dict[str, subprocess.Popen] = {}
        # The same isolation tests/conftest.py gives every service: a free loopback
        # port for Zenoh, no scouting, no peers, and no tokens (loopback only).
        self.env = {**os.environ, "MDSSB_TOKENS": "", "MDSSB_ZENOH_CONNECT": "",
                    "MDSSB_ZENOH_MULTICAST": "false", "MDSSB_ZENOH_LISTEN": "tcp/127.0.0.1:0"}

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.folder / f"{name}.log").open("wb")
        process = subprocess.Popen([str(MDSSB), *args], stdout=log, stderr=subprocess.STDOUT,
                                   env=self.env, start_new_session=True)
        log.close()
        self.started[name] = process
        return process

    def log(self, name: str) -> str:
        return (self.folder / f"{name}.log").read_text(errors="replace")

    def alive(self, name: str) -> bool:
        process = self.started[name]
        assert process.poll() is None, f"{name} exited {process.returncode}:\n{self.log(name)}"
        return True

    def kill_all(self) -> None:
        for process in self.started.values():
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for process in self.started.values():
            process.wait(timeout=10)


def children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


@pytest.mark.timeout(150)
def test_one_migration_two_workers_and_a_service_that_runs_no_jobs(database, tmp_path):
    assert MDSSB.exists(), f"the mdssb command is not installed beside {sys.executable}"
    processes = Processes(tmp_path)
    try:
        migration = subprocess.run(
            [str(MDSSB), "migrate", "--database-url", database, "--data-dir",
             str(tmp_path / "migrate")], capture_output=True, text=True, env=processes.env,
            timeout=60)
        assert migration.returncode == 0, migration.stderr
        head = ScriptDirectory.from_config(migrate.alembic_config(database)).get_current_head()
        assert migrate.current(database) == head
        assert f"database at revision {head}" in migration.stdout
        assert "Running upgrade" in migration.stderr

        workers = {}
        for name in ("worker-1", "worker-2"):
            workers[name] = processes.start(
                name, "worker", "--database-url", database, "--data-dir",
                str(tmp_path / name), "--workers", "1")
        port, zenoh_port = free_port(), free_port()
        service = processes.start(
            "service", "serve", "--host", "127.0.0.1", "--port", str(port), "--workers", "0",
            "--database-url", database, "--data-dir", str(tmp_path / "service"),
            "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", "--log-level", "warning")

        # A worker prints its dispatcher's name once it claims jobs.
        names = {}
        for name in workers:
            line = wait_until(
                lambda name=name: processes.alive(name) and next(
                    (ln for ln in processes.log(name).splitlines()
                     if ln.startswith("mdssb worker ")), None),
                f"{name} to start", timeout=60)
            names[name] = line.removeprefix("mdssb worker ").partition(": ")[0]
            assert f" on {database}" in line
        assert {n.split(":")[1] for n in names.values()} == {str(w.pid) for w in
                                                             workers.values()}

        base = f"http://127.0.0.1:{port}"

        def ready():
            processes.alive("service")
            try:
                return httpx.get(f"{base}/readyz", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        wait_until(ready, "the service to be ready", timeout=60)

        with httpx.Client(base_url=base, timeout=30) as client:
            live = client.get("/v1/live")
            assert live.status_code == 200
            assert live.json()["endpoints"] == [f"tcp/127.0.0.1:{zenoh_port}"]

            ids = []
            for e in synthetic.library(4, seed=71):
                r = client.post("/v1/extractions", json=e.to_dict())
                assert r.status_code == 201, r.text
                ids.append(r.json()["id"])
            submitted = []
            for _ in range(JOBS):
                r = client.post("/v1/jobs", json={"params": {"n_bootstrap": 0},
                                                  "filter": {"ids": ids}})
                assert r.status_code == 202, r.text
                assert r.json()["status"] == "queued"
                submitted.append(r.json()["id"])

            def finished():
                for name in processes.started:
                    processes.alive(name)
                jobs = [client.get(f"/v1/jobs/{i}").json() for i in submitted]
                done = all(j["status"] in ("succeeded", "failed", "cancelled") for j in jobs)
                return jobs if done else None

            jobs = wait_until(finished, f"{JOBS} jobs to finish", timeout=90)
            assert [j["status"] for j in jobs] == ["succeeded"] * JOBS, \
                [(j["status"], j["error"]) for j in jobs]
            for job in jobs:
                assert job["attempts"] == 1, job
                assert job["executor"] == "process", job
                owners = [n for n, dispatcher in names.items()
                          if job["worker"].startswith(f"{dispatcher}:")]
                assert len(owners) == 1, (job["worker"], names)
                assert client.get(f"/v1/libraries/{job['library_id']}").status_code == 200
            by = {n for n, dispatcher in names.items() for job in jobs
                  if job["worker"].startswith(f"{dispatcher}:")}
            # One slot each and jobs that outlast a poll: both workers take part.
            assert by == set(workers), [j["worker"] for j in jobs]
            assert all(f":{service.pid}:" not in job["worker"] for job in jobs)
            # The schema was already there: neither the workers nor the service migrated.
            for name in processes.started:
                assert "Running upgrade" not in processes.log(name), processes.log(name)
            # Not even a spare: a service without job slots starts no job process.
            assert children(service.pid) == []
            assert all(children(w.pid) for w in workers.values())
    finally:
        processes.kill_all()
