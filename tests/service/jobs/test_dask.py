"""Jobs on a real Dask cluster: a scheduler and two workers as processes on loopback.

The service runs on PostgreSQL with ``--executor tcp://127.0.0.1:<port>``; the
workers read the samples from the same database. Killing a worker, the scheduler or
cancelling shows the job table staying the truth.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from distributed import Client
from sqlalchemy import func, select
from support import fresh_postgres_database, kill_all, start_service, wait_until

from mdssb import sweep, synthetic
from service.jobs.compute import build_library, chunk_features
from service.jobs.params import JobParams
from service.live.transport import free_port
from service.store import queries
from service.store.engine import make_engine, make_sessionmaker, transaction
from service.store.models import Library, Sweep

BIN = Path(sys.executable).parent
#: Enough work that a job is still computing when a test acts on it.
SLOW = {"n_bootstrap": 10, "l_seg": 50}


class Cluster:
    """`dask scheduler` and `dask worker` processes (no nanny: a killed worker stays dead)."""

    def __init__(self, logs: Path):
        self.port, self.logs = free_port(), logs
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.scheduler: subprocess.Popen | None = None
        self.workers: dict[str, subprocess.Popen] = {}

    def _spawn(self, name: str, *command: str) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "a")
        return subprocess.Popen([str(BIN / "dask"), *command], stdout=log, stderr=log,
                                cwd=Path(__file__).parents[3], start_new_session=True)

    def start_scheduler(self) -> None:
        self.scheduler = self._spawn("scheduler", "scheduler", "--host", "127.0.0.1",
                                     "--port", str(self.port), "--no-dashboard")

    def start_worker(self, name: str) -> None:
        self.workers[name] = self._spawn(
            name, "worker", self.address, "--name", name, "--nthreads", "1", "--no-nanny",
            "--no-dashboard", "--host", "127.0.0.1", "--memory-limit", "0",
            "--preload", "service.jobs.dask_executor")

    def addresses(self) -> dict[str, str]:
        """Worker name -> address, of the workers the scheduler knows."""
        with Client(self.address, timeout=10, set_as_default=False) as client:
            info = client.scheduler_info(n_workers=-1)["workers"]
        return {w["name"]: address for address, w in info.items()}

    def wait_for_workers(self, n: int) -> dict[str, str]:
        return wait_until(lambda: (lambda a: a if len(a) == n else None)(self.addresses()),
                          f"{n} Dask workers", timeout=60)

    def kill(self, process: subprocess.Popen) -> None:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=10)

    def restore(self) -> None:
        """Start again the scheduler and the workers a test killed, under their names."""
        if self.scheduler is not None and self.scheduler.poll() is not None:
            self.start_scheduler()
        for name, process in list(self.workers.items()):
            if process.poll() is not None:
                self.start_worker(name)
        self.wait_for_workers(len(self.workers))

    def stop(self) -> None:
        for process in [*self.workers.values(), self.scheduler]:
            if process is not None and process.poll() is None:
                self.kill(process)


@contextmanager
def dask_cluster(logs: Path, n_workers: int = 2, wait: bool = True):
    """The cluster's processes, once its workers are known to the scheduler (or at once,
    not ``wait``: `Cluster.wait_for_workers` tells then)."""
    cluster = Cluster(logs)
    cluster.start_scheduler()
    try:
        for k in range(n_workers):
            cluster.start_worker(f"w{k}")
        if wait:
            cluster.wait_for_workers(n_workers)
        yield cluster
    finally:
        cluster.stop()


@contextmanager
def service_on(cluster: Cluster, data_dir: Path, database_url: str, workers: int = 2):
    port = free_port()
    with open(data_dir / "service.log", "a") as log:
        process = start_service(data_dir, port, workers=workers, zenoh_port=free_port(),
                                database_url=database_url, log=log,
                                args=("--executor", cluster.address))
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60)
    try:
        yield client
    finally:
        client.close()
        kill_all(process)


def upload(client: httpx.Client, n: int, seed: int) -> list[str]:
    return [client.post("/v1/extractions", json=e.to_dict()).json()["id"]
            for e in synthetic.library(n, seed=seed)]


def submit(client: httpx.Client, body: dict) -> str:
    answer = client.post("/v1/jobs", json=body)
    assert answer.status_code == 202, answer.text
    return answer.json()["id"]


def settled(client: httpx.Client, job_id: str, timeout: float = 240) -> dict:
    return wait_until(lambda: (lambda s: s if s["status"] in ("succeeded", "failed",
                                                              "cancelled") else None)(
        client.get(f"/v1/jobs/{job_id}").json()), f"job {job_id} to settle", timeout=timeout)


def computing(client: httpx.Client, job_id: str) -> dict:
    """The job once a Dask worker is computing it and it has reported progress."""
    return wait_until(lambda: (lambda s: s if s["node"] and s["progress"] > 0 else None)(
        client.get(f"/v1/jobs/{job_id}").json()), "the job to compute on Dask", timeout=120)


def results_of(url: str, job_id: str) -> tuple[int, int]:
    """How many libraries and sweeps a job wrote."""
    sessions = make_sessionmaker(make_engine(url))
    with transaction(sessions, read_only=True) as session:
        return tuple(session.scalar(select(func.count()).select_from(table)
                                    .where(table.job_id == job_id))
                     for table in (Library, Sweep))


@pytest.fixture(scope="module")
def database():
    with fresh_postgres_database("mdssb_dask") as url:
        yield url


@pytest.fixture(scope="module")
def running(database, tmp_path_factory):
    """A cluster and a service using it, with 24 expert extractions uploaded."""
    folder = tmp_path_factory.mktemp("dask")
    # The service starts and takes the uploads while the cluster boots: it connects to
    # the scheduler only once a job is queued.
    with dask_cluster(folder, wait=False) as cluster, \
            service_on(cluster, folder, database) as client:
        ids = upload(client, 24, seed=41)
        cluster.wait_for_workers(len(cluster.workers))
        yield cluster, client, ids


@pytest.mark.timeout(300)
def test_a_job_runs_on_dask_says_where_and_equals_the_local_result(running, database):
    cluster, client, ids = running
    params = {"n_bootstrap": 0, "n_shards": 3}
    state = settled(client, submit(client, {"params": params, "filter": {"ids": ids}}))
    assert state["status"] == "succeeded", state["error"]
    assert state["executor"] == "dask"
    assert state["node"] in cluster.addresses().values()
    assert state["attempts"] == 1
    # The same work in this process, chunk after chunk and shard after shard: the
    # cluster's parallel chunks and shards change nothing.
    sessions = make_sessionmaker(make_engine(database))
    with transaction(sessions, read_only=True) as session:
        local = build_library(queries.recordings(session, ids), JobParams(**params))
        stored = session.get(Library, state["library_id"])
        assert stored.extraction_ids == ids
        assert json.loads(stored.model) == json.loads(local["model"])
        assert stored.prevalence == local["prevalence"]


@pytest.mark.timeout(300)
def test_a_sweep_job_on_dask_is_served_as_a_table_and_a_figure(running, database):
    _, client, ids = running
    grid = {"l_seg": [50, 100], "m_sim": ["auto"], "q": [0.3, 0.6]}
    state = settled(client, submit(client, {"kind": "sweep", "params": {"n_bootstrap": 2},
                                            "grid": grid, "filter": {"ids": ids[:12]}}))
    assert state["status"] == "succeeded", state["error"]
    assert state["kind"] == "sweep" and state["library_id"] is None
    table = client.get(f"/v1/sweeps/{state['sweep_id']}").json()
    assert table["job_id"] == state["id"] and table["n_extractions"] == 12
    assert [(r["l_seg"], r["q"]) for r in table["rows"]] == [(50, 0.3), (50, 0.6),
                                                             (100, 0.3), (100, 0.6)]
    sessions = make_sessionmaker(make_engine(database))
    with transaction(sessions, read_only=True) as session:
        recordings = queries.recordings(session, ids[:12])
    expected = sweep(chunk_features(recordings, JobParams()), l_seg=grid["l_seg"],
                     m_sim=grid["m_sim"], q=grid["q"], n_bootstrap=2)
    assert table["rows"] == json.loads(json.dumps(expected))
    figure = client.get(f"/v1/sweeps/{state['sweep_id']}/figures/scores.svg")
    assert figure.status_code == 200 and figure.headers["content-type"] == "image/svg+xml"
    assert client.get("/v1/sweeps").json()["total"] >= 1


#: A sweep that keeps both workers busy for tens of seconds (36 points, each refitted 10
#: times for its stability score).
LONG_SWEEP = {"kind": "sweep", "params": {"n_bootstrap": 10},
              "grid": {"l_seg": [30, 40, 50, 60, 70, 80], "q": [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]}}


@pytest.mark.timeout(300)
def test_a_cancelled_dask_sweep_stops_its_points_and_writes_nothing(running, database):
    cluster, client, ids = running
    job_id = submit(client, {**LONG_SWEEP, "filter": {"ids": ids}})
    with Client(cluster.address, timeout=10, set_as_default=False) as dask:
        # Preprocessing done: the points are tasks on the cluster.
        wait_until(lambda: client.get(f"/v1/jobs/{job_id}").json()["progress"] >= 0.6
                   and sum(map(len, dask.processing().values())) > 1,
                   "the sweep's points to run", timeout=120)
        assert client.post(f"/v1/jobs/{job_id}/cancel").status_code == 200
        assert settled(client, job_id)["status"] == "cancelled"
        # The points not yet done are cancelled with the job: the cluster is idle once
        # the ones already running end (seconds), not after the whole grid.
        wait_until(lambda: not any(dask.processing().values()), "the cluster to go idle",
                   timeout=15)
    assert results_of(database, job_id) == (0, 0)


@contextmanager
def slow_job_computing(running, url: str):
    """A slow job computing on the module's cluster and service; whatever of the cluster
    the test kills is started again after it, so the next test finds it whole."""
    cluster, client, ids = running
    try:
        job_id = submit(client, {"params": SLOW, "filter": {"ids": ids}})
        yield url, cluster, client, job_id, computing(client, job_id)
    finally:
        cluster.restore()


@pytest.mark.timeout(400)
def test_a_dask_worker_killed_mid_job_reruns_it_elsewhere_once(running, database):
    with slow_job_computing(running, database) as (url, cluster, client, job_id, job):
        first = job["node"]
        names = {address: name for name, address in cluster.addresses().items()}
        cluster.kill(cluster.workers[names[first]])
        state = settled(client, job_id)
        assert state["status"] == "succeeded", state["error"]
        assert state["node"] != first and state["node"] in names
        assert state["attempts"] == 2
        assert results_of(url, job_id) == (1, 0)


@pytest.mark.timeout(400)
def test_a_lost_scheduler_requeues_the_job_and_it_runs_once_it_is_back(running, database):
    with slow_job_computing(running, database) as (url, cluster, client, job_id, _):
        cluster.kill(cluster.scheduler)
        for worker in cluster.workers.values():
            cluster.kill(worker)
        queued = wait_until(lambda: (lambda s: s if s["status"] == "queued" else None)(
            client.get(f"/v1/jobs/{job_id}").json()), "the job back in the queue", timeout=60)
        assert "scheduler was lost" in queued["error"]
        cluster.start_scheduler()
        for name in list(cluster.workers):
            cluster.start_worker(name)
        state = settled(client, job_id)
        assert state["status"] == "succeeded", state["error"]
        assert state["attempts"] == 2
        assert results_of(url, job_id) == (1, 0)


def test_a_bad_executor_is_refused_naming_the_setting(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "service.cli", "worker", "--database-url",
         f"sqlite:///{tmp_path / 'w.db'}", "--data-dir", str(tmp_path), "--executor",
         "dask-scheduler:8786"], capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "executor" in out.stderr and "tcp://host:port" in out.stderr


def test_jobs_wait_in_the_queue_while_no_scheduler_answers(tmp_path):
    port = free_port()
    url = f"sqlite:///{tmp_path / 'q.db'}"
    with open(tmp_path / "service.log", "w") as log:
        process = start_service(tmp_path, port, workers=1, zenoh_port=free_port(),
                                database_url=url, log=log,
                                args=("--executor", f"tcp://127.0.0.1:{free_port()}"))
    try:
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)
        ids = upload(client, 3, seed=3)
        job_id = submit(client, {"params": {"n_bootstrap": 0}, "filter": {"ids": ids}})
        # The dispatcher has tried the scheduler (and says so) however busy the machine,
        # and the job is still queued, no attempt spent on it.
        wait_until(lambda: "no Dask scheduler at" in (tmp_path / "service.log").read_text(),
                   "the dispatcher to report the missing scheduler", timeout=60)
        time.sleep(1)
        state = client.get(f"/v1/jobs/{job_id}").json()
        assert (state["status"], state["attempts"]) == ("queued", 0)
    finally:
        kill_all(process)
