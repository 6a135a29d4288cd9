"""10x and 100x the study's library through the API: the local pool against Dask.

    .venv/bin/python benchmarks/bench_scale.py --scales 10,100

For each scale: a fresh PostgreSQL database on the machine's server, the library
uploaded once as npz (synthetic, 60 s per extraction; the upload is reported but is
not what is compared), then the same job (default parameters, ``n_bootstrap`` 0)

- with the local pool: `mdssb serve --workers 1` (one job process), and
- with Dask: a `dask scheduler` and two `dask worker` processes (one thread each, no
  nanny) on loopback, and `mdssb serve --executor tcp://...`.

Each is timed from submission to success, and the peak resident memory of everything
taking part (service, job process, scheduler, workers: the sum of their RSS, sampled
every 0.2 s) is recorded. Both libraries must be the same (their model JSON is
compared), so the two figures are of the same work.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np
import psutil

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import postgres_database  # noqa: E402

from mdssb import synthetic  # noqa: E402
from service.jobs.compute import FITTED, PREPROCESSED  # noqa: E402
from service.live.transport import free_port  # noqa: E402

PAPER_EXTRACTIONS = 110
BIN = Path(sys.executable).parent
PARAMS = {"n_bootstrap": 0}


def spawn(*command: str, env: dict | None = None) -> subprocess.Popen:
    # One BLAS thread per process everywhere: two Dask workers with two threads each
    # would oversubscribe the 2 cores, and the local pool is measured alike.
    return subprocess.Popen(list(command), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1",
                                 "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                                 **(env or {})})


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, 9)
        process.wait(timeout=30)


@contextmanager
def service(url: str, folder: str, *args: str):
    port = free_port()
    process = spawn(sys.executable, "-m", "service.cli", "serve", "--port", str(port),
                    "--data-dir", folder, "--database-url", url, "--log-level", "warning",
                    "--zenoh-listen", "tcp/127.0.0.1:0", *args, env={"MDSSB_TOKENS": ""})
    client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=300)
    try:
        for _ in range(600):
            try:
                if client.get("/readyz").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        else:
            raise SystemExit("the service did not start")
        yield client, process
    finally:
        client.close()
        stop(process)


@contextmanager
def dask_cluster(n_workers: int = 2):
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    processes = [spawn(str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
                       str(port), "--no-dashboard")]
    time.sleep(2)
    processes += [spawn(str(BIN / "dask"), "worker", address, "--nthreads", "1",
                        "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                        "--memory-limit", "0", "--preload", "service.jobs.dask_executor")
                  for _ in range(n_workers)]
    from distributed import Client

    with Client(address, timeout=30) as client:
        client.wait_for_workers(n_workers, timeout=60)
    try:
        yield address, processes
    finally:
        for process in processes:
            stop(process)


class PeakMemory:
    """The largest sum of RSS over some process trees, sampled in a thread."""

    def __init__(self, roots):
        self.roots = [psutil.Process(p.pid) for p in roots]
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self):
        while not self._stop.wait(0.2):
            total = 0
            for root in self.roots:
                try:
                    for p in [root, *root.children(recursive=True)]:
                        total += p.memory_info().rss
                except psutil.Error:
                    continue
            self.peak = max(self.peak, total)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def npz(e) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, t=e.t, position=e.position, quaternion=e.quaternion, force=e.force,
             torque=e.torque)
    return buffer.getvalue()


def upload(client: httpx.Client, n: int) -> float:
    codes = [e.tooth for e in synthetic.library(PAPER_EXTRACTIONS, seed=0)]
    start = time.perf_counter()
    for i in range(n):
        e = synthetic.extraction(codes[i % len(codes)], seed=i, duration_s=60.0)
        r = client.post("/v1/extractions", content=npz(e), params={
            "tooth": e.tooth, "operator": f"surgeon-{i % 7}", "operator_level": "expert",
            "successful": "true"}, headers={"content-type": "application/x-npz"})
        assert r.status_code == 201, r.text
    return time.perf_counter() - start


def run_job(client: httpx.Client, roots) -> dict:
    reached = {}
    with PeakMemory(roots) as memory:
        start = time.perf_counter()
        job = client.post("/v1/jobs", json={"params": PARAMS}).json()
        while job["status"] not in ("succeeded", "failed"):
            time.sleep(0.2)
            job = client.get(f"/v1/jobs/{job['id']}").json()
            for mark in (PREPROCESSED, FITTED):
                if job["progress"] >= mark and mark not in reached:
                    reached[mark] = time.perf_counter() - start
        seconds = time.perf_counter() - start
    assert job["status"] == "succeeded", job["error"]
    library = client.get(f"/v1/libraries/{job['library_id']}").json()
    computing = (datetime.fromisoformat(job["finished_at"])
                 - datetime.fromisoformat(job["started_at"])).total_seconds()
    preprocessed = reached.get(PREPROCESSED, seconds)
    fitted = reached.get(FITTED, seconds)
    return {"seconds": round(seconds, 1), "computing_s": round(computing, 1),
            # Phases as the job's progress shows them (polled every 0.2 s): reading and
            # preprocessing; the fit; the analyses, the model's JSON and the write.
            "preprocess_s": round(preprocessed, 1), "fit_s": round(fitted - preprocessed, 1),
            "rest_s": round(seconds - fitted, 1),
            "peak_mb": round(memory.peak / 2**20), "executor": job["executor"],
            "primitives": len(library["primitives"]),
            "library": hashlib.sha256(json.dumps(library["primitives"], sort_keys=True)
                                      .encode()).hexdigest()[:12]}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scales", default="10,100")
    args = parser.parse_args()
    rows = []
    for scale in [int(s) for s in args.scales.split(",")]:
        n = PAPER_EXTRACTIONS * scale
        with tempfile.TemporaryDirectory() as folder, \
                postgres_database(f"mdssb_bench_{scale}x") as url:
            with service(url, folder, "--workers", "0") as (client, _):
                upload_s = upload(client, n)
            with service(url, folder, "--workers", "1") as (client, process):
                time.sleep(3)  # its spare job process imports first
                local = run_job(client, [process])
            with dask_cluster() as (address, cluster), \
                    service(url, folder, "--workers", "1", "--executor", address) as (
                        client, process):
                dask = run_job(client, [process, *cluster])
        row = {"scale": scale, "extractions": n, "upload_s": round(upload_s, 1),
               "local": local, "dask": dask,
               "same_library": local["library"] == dask["library"]}
        print(json.dumps(row), flush=True)
        rows.append(row)
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
