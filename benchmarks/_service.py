"""A real `mdssb serve` for the benchmarks that measure the service, and a library in it.

Unlike `_common`, importing this pins nothing: the service and its job processes are
children of the benchmark and share the machine as they would in use.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from mdssb import synthetic  # noqa: E402

#: The teeth the benchmarks' students extract, one after the other.
TEETH = (11, 21, 13, 33, 24, 45, 16, 36)


def serve(folder: str, port: int, *, zenoh_port: int = 0, tokens: str = "",
          env: dict | None = None) -> subprocess.Popen:
    """`mdssb serve` on loopback (HTTP ``port``, Zenoh ``zenoh_port``; 0: any free one,
    never Zenoh's default) with one job worker, once /readyz answers; its own process
    group, so that one killpg stops it and its workers."""
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--data-dir",
         folder, "--workers", "1", "--log-level", "warning",
         "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"],
        start_new_session=True, env={**os.environ, "MDSSB_TOKENS": tokens, **(env or {})})
    for _ in range(300):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz").status_code == 200:
                return process
        except httpx.HTTPError:
            pass
        if process.poll() is not None:
            break
        time.sleep(0.1)
    process.kill()
    raise SystemExit("the service did not start")


class Served:
    """A running `mdssb serve` (see `served`); `kill_and_restart` replaces its process."""

    def __init__(self, folder: str, port: int, **options):
        self.folder, self.port, self.options = folder, port, options
        self.process = serve(folder, port, **options)

    def kill_and_restart(self) -> None:
        """SIGKILL to the service and its job processes, then a new one on the same
        folder and ports, once it answers."""
        os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout=30)
        self.process = serve(self.folder, self.port, **self.options)


@contextmanager
def served(folder: str, port: int, **options) -> Iterator[Served]:
    """`serve` for the length of the block, then SIGTERM to its process group."""
    service = Served(folder, port, **options)
    try:
        yield service
    finally:
        os.killpg(service.process.pid, signal.SIGTERM)
        service.process.wait(timeout=60)


@contextmanager
def postgres_database(name: str) -> Iterator[str]:
    """A new database ``name`` on the machine's PostgreSQL, its SQLAlchemy URL; dropped
    after the block."""
    import psycopg

    admin = "host=127.0.0.1 port=5432 user=postgres dbname=postgres"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        conn.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    finally:
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def build_library(client: httpx.Client, n: int, seed: int = 0) -> str:
    """Upload ``n`` synthetic expert extractions and build a library of them with a real
    job (no bootstrap); its id."""
    ids = []
    for e in synthetic.library(n, seed=seed):
        r = client.post("/v1/extractions", json=e.to_dict())
        if r.status_code != 201:
            raise SystemExit(f"upload refused: {r.text}")
        ids.append(r.json()["id"])
    job = client.post("/v1/jobs", json={"params": {"n_bootstrap": 0},
                                        "filter": {"ids": ids}}).json()
    while (state := client.get(f"/v1/jobs/{job['id']}").json())["status"] != "succeeded":
        if state["status"] in ("failed", "cancelled"):
            raise SystemExit(f"library job {state['status']}: {state['error']}")
        time.sleep(0.2)
    return state["library_id"]
