"""A job whose process keeps dying ends failed, with the reason, after max_attempts.

Its own database: a dispatcher of another test's app must not pick the job up.
"""

from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings


def test_jobs_fail_after_max_attempts_when_the_process_keeps_dying(tmp_path, wait):
    # 64 MB of address space is too little to even import numpy: every attempt dies.
    settings = Settings(data_dir=tmp_path, workers=1,
                        max_attempts=2, worker_memory_mb=64)
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        r = client.post("/v1/jobs", json={"filter": {"operator": "nobody"}})
        done = wait(client, r.json()["id"], timeout=60)
    assert done["status"] == "failed" and done["attempts"] == 2, done["error"]
    assert "gave up after 2 attempts" in done["error"]
