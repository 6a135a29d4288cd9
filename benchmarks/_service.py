"""A real `mdssb serve` for the benchmarks that measure the service, and a library in it.

Unlike `_common`, importing this pins nothing: the service and its job processes are
children of the benchmark and share the machine as they would in use.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import httpx

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from mdssb import synthetic  # noqa: E402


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
