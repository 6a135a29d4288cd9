"""The service over loopback HTTP: uploads, a paper-scale job, library fetch latency.

    .venv/bin/python benchmarks/bench_api.py

Starts `mdssb serve` (SQLite in a temporary folder, 1 job worker) in its own process,
uploads the study's 110 extractions as JSON and then as npz, runs an MDSSB job through
the API and the same work directly (a few rounds: the machine is noisy), and times
GET /v1/libraries/{id}.
"""

from __future__ import annotations

import io
import json
import os
import signal
import statistics
import sys
import tempfile
import time
from datetime import datetime

import httpx

# No BLAS threads, as in the other benchmarks (_common.py) but without pinning a CPU: the
# service and its job processes inherit this. With two BLAS threads on the 2 cores, their
# spinning against the service and the client swung the job's figure by seconds from one
# run to the next, the direct calls (with an idle service beside them) much less.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from _service import serve  # noqa: E402

from mdssb import MDSSB, preprocess_many, synthetic  # noqa: E402
from service.jobs.compute import build_library  # noqa: E402
from service.jobs.params import JobParams  # noqa: E402
from service.live.transport import free_port  # noqa: E402

# Not a fixed port: on a shared machine two runs would otherwise talk to one service.
PORT = free_port()
ROUNDS = 5
#: After a job the service starts the process for the next one (1-2 s of imports); a
#: user reading a result leaves it that time, and the direct runs should not share the
#: CPU with it.
PAUSE_S = 3.0


def npz(e) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, t=e.t, position=e.position, quaternion=e.quaternion, force=e.force,
             torque=e.torque)
    return buffer.getvalue()


def arrays(e) -> dict:
    return {"t": e.t, "position": e.position, "quaternion": e.quaternion, "force": e.force,
            "torque": e.torque}


def timed(run) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def _seconds(job, since: str, until: str) -> float:
    return (datetime.fromisoformat(job[until]) - datetime.fromisoformat(job[since])
            ).total_seconds()


def one_round(client, params, stored) -> dict:
    """A job through the API, then the same work called directly, in seconds.

    The job's own time stamps split the API figure: ``claimed_s`` from submission to a
    process taking it, ``in_process_s`` from there to the library stored.
    """
    time.sleep(PAUSE_S)
    start = time.perf_counter()
    job = client.post("/v1/jobs", json={"params": params}).json()
    while job["status"] not in ("succeeded", "failed"):
        time.sleep(0.05)
        job = client.get(f"/v1/jobs/{job['id']}").json()
    through_api = time.perf_counter() - start
    assert job["status"] == "succeeded", job
    time.sleep(PAUSE_S)
    # What the bare algorithm costs, and what the job computes: the same preprocessing
    # and fit, plus the chunked preprocessing, the analyses and the model's JSON.
    fit = timed(lambda: MDSSB(m_sim=params["m_sim"], n_bootstrap=0).fit(
        preprocess_many([{**a, "tooth_frame": frame} for _, _, frame, a in stored])))
    job_direct = timed(lambda: build_library(stored, JobParams(**params)))
    return {"job": job, "job_through_api_s": through_api,
            "claimed_s": _seconds(job, "created_at", "started_at"),
            "in_process_s": _seconds(job, "started_at", "finished_at"),
            "same_fit_direct_s": fit, "same_job_direct_s": job_direct}


def main():
    library = [synthetic.extraction(e.tooth, seed=i, duration_s=60.0)
               for i, e in enumerate(synthetic.library(110, seed=0))]
    out = {}
    # A client holding the arrays pays for encoding them too, but that cost is its
    # encoder's (Python's json here; a faster one takes half), not the service's: it is
    # reported on its own and the uploads are timed from the first byte sent.
    start = time.perf_counter()
    bodies = [json.dumps(e.to_dict()).encode() for e in library]
    out["client_json_encode_s"] = round(time.perf_counter() - start, 2)
    start = time.perf_counter()
    binaries = [npz(e) for e in library]
    out["client_npz_encode_s"] = round(time.perf_counter() - start, 2)
    with tempfile.TemporaryDirectory() as folder:
        service = serve(folder, PORT)
        try:
            with httpx.Client(base_url=f"http://127.0.0.1:{PORT}", timeout=120) as client:
                # Ready, the service still spawns its spare job process (1-2 s of
                # imports); uploads to a service that has been up share no CPU with it.
                time.sleep(PAUSE_S)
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
                # The default filter: every successful expert upload, JSON and npz alike,
                # so the direct runs work on the library twice over, as stored (the npz
                # uploads carry no tooth frame).
                stored = [(str(k), e.group, e.tooth_frame if k < len(library) else None,
                           arrays(e)) for k, e in enumerate(library * 2)]
                rounds = [one_round(client, params, stored) for _ in range(ROUNDS)]
                # Other work shares the machine and only ever adds time: the best round
                # of each measure is the figure (as timeit has it), the median shows
                # the spread, and the overhead is the difference of the best.
                for key in rounds[0]:
                    if key != "job":
                        runs = [r[key] for r in rounds]
                        out[key] = round(min(runs), 2)
                        out[key + "_median"] = round(statistics.median(runs), 2)
                out["api_overhead_s"] = round(out["job_through_api_s"]
                                              - out["same_job_direct_s"], 2)
                out["api_overhead_vs_fit_s"] = round(out["job_through_api_s"]
                                                     - out["same_fit_direct_s"], 2)
                job = rounds[-1]["job"]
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
