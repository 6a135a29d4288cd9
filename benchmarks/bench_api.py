"""The service over loopback HTTP: uploads, a paper-scale job, library fetch latency.

    .venv/bin/python benchmarks/bench_api.py

Starts `mdssb serve` (SQLite in a temporary folder, 1 job worker) in its own process,
uploads the study's 110 extractions as JSON and then as npz, runs one MDSSB job
through the API and the same fit directly, and times GET /v1/libraries/{id}.
"""

from __future__ import annotations

import io
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from mdssb import MDSSB, preprocess_many, synthetic  # noqa: E402

PORT = 8765


def serve(folder):
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(PORT), "--data-dir",
         folder, "--workers", "1", "--log-level", "warning"],
        start_new_session=True, env={**os.environ, "MDSSB_TOKENS": ""})
    for _ in range(300):
        try:
            if httpx.get(f"http://127.0.0.1:{PORT}/readyz").status_code == 200:
                return process
        except httpx.HTTPError:
            time.sleep(0.1)
    raise SystemExit("service did not start")


def npz(e) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, t=e.t, position=e.position, quaternion=e.quaternion, force=e.force,
             torque=e.torque)
    return buffer.getvalue()


def main():
    library = [synthetic.extraction(e.tooth, seed=i, duration_s=60.0)
               for i, e in enumerate(synthetic.library(110, seed=0))]
    bodies = [json.dumps(e.to_dict()).encode() for e in library]
    binaries = [npz(e) for e in library]
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        service = serve(folder)
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{PORT}", timeout=120) as client:
                start = time.perf_counter()
                for body in bodies:
                    r = client.post("/v1/extractions", content=body,
                                    headers={"content-type": "application/json"})
                    assert r.status_code == 201, r.text
                out["upload_110_json_s"] = round(time.perf_counter() - start, 2)
                out["json_mb"] = round(sum(map(len, bodies)) / 1e6, 1)
                start = time.perf_counter()
                for e, body in zip(library, binaries, strict=True):
                    r = client.post("/v1/extractions", content=body, params={
                        "tooth": e.tooth, "operator": "npz", "operator_level": "expert",
                        "successful": "true"}, headers={"content-type": "application/x-npz"})
                    assert r.status_code == 201, r.text
                out["upload_110_npz_s"] = round(time.perf_counter() - start, 2)
                out["npz_mb"] = round(sum(map(len, binaries)) / 1e6, 1)
                params = {"m_sim": 0.0007278510529289727, "n_bootstrap": 0}
                start = time.perf_counter()
                # The default filter: every successful expert upload, JSON and npz alike,
                # so the direct fit below runs on the library twice over.
                job = client.post("/v1/jobs", json={"params": params}).json()
                while job["status"] not in ("succeeded", "failed"):
                    time.sleep(0.05)
                    job = client.get(f"/v1/jobs/{job['id']}").json()
                out["job_through_api_s"] = round(time.perf_counter() - start, 2)
                assert job["status"] == "succeeded", job
                start = time.perf_counter()
                MDSSB(m_sim=params["m_sim"], n_bootstrap=0).fit(preprocess_many(library * 2))
                out["same_fit_direct_s"] = round(time.perf_counter() - start, 2)
                out["api_overhead_s"] = round(out["job_through_api_s"] - out["same_fit_direct_s"],
                                              2)
                latencies = []
                for _ in range(50):
                    start = time.perf_counter()
                    assert client.get(f"/v1/libraries/{job['library_id']}").status_code == 200
                    latencies.append(time.perf_counter() - start)
                latencies.sort()
                out["library_get_p50_ms"] = round(1e3 * statistics.median(latencies), 1)
                out["library_get_p99_ms"] = round(1e3 * latencies[int(0.99 * len(latencies))], 1)
        finally:
            os.killpg(service.pid, signal.SIGTERM)
            service.wait(timeout=30)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
