import os
import signal
import time

import pytest
from fastapi.testclient import TestClient

from mdssb import synthetic
from service.app import create_app
from service.jobs.compute import FITTED, PREPROCESSED
from service.jobs.runner import Superseded, progress_writer
from service.settings import Settings
from service.store.models import Job, Library


@pytest.fixture(scope="module")
def pool(database_url, tmp_path_factory):
    settings = Settings(database_url=database_url, data_dir=tmp_path_factory.mktemp("jobs"),
                        workers=1, max_attempts=2)
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        for i, e in enumerate(synthetic.library(8, seed=9)):
            body = e.to_dict()
            body["operator"] = "pool-test"
            assert client.post("/v1/extractions", json=body).status_code == 201, i
        yield client


def submit(client, **params):
    body = {"params": {"n_bootstrap": 0, **params}, "filter": {"operator": "pool-test"}}
    r = client.post("/v1/jobs", json=body)
    assert r.status_code == 202, r.text
    return r.json()


def test_a_job_runs_to_a_library(wait, pool):
    job = submit(pool)
    assert job["status"] == "queued" and job["progress"] == 0.0
    done = wait(pool, job["id"])
    assert done["status"] == "succeeded", done
    assert done["progress"] == 1.0 and done["attempts"] == 1
    assert done["executor"] == "process" and done["worker"]
    with pool.app.state.sessions() as session:
        library = session.get(Library, done["library_id"])
        assert library.job_id == job["id"] and len(library.extraction_ids) == 8
        assert library.prevalence["groups"]
    listed = pool.get("/v1/jobs", params={"status": "succeeded"}).json()
    assert job["id"] in [j["id"] for j in listed["items"]]


def test_cancel_a_queued_and_a_running_job(wait, pool):
    job = submit(pool)
    running = wait(pool, job["id"], states=("running", "succeeded"))
    cancelled = pool.post(f"/v1/jobs/{job['id']}/cancel")
    if running["status"] == "succeeded":
        assert cancelled.status_code == 409
        return
    assert cancelled.status_code == 200
    assert wait(pool, job["id"])["status"] == "cancelled"
    with pool.app.state.sessions() as session:
        assert session.query(Library).filter_by(job_id=job["id"]).count() == 0
    assert pool.post(f"/v1/jobs/{job['id']}/cancel").status_code == 409


def test_a_killed_worker_process_is_retried(wait, pool):
    job = submit(pool)
    wait(pool, job["id"], states=("running",))
    dispatcher = pool.app.state.dispatcher
    deadline = time.monotonic() + 10
    while job["id"] not in dispatcher.running and time.monotonic() < deadline:
        time.sleep(0.05)
    process, _ = dispatcher.running[job["id"]]
    os.kill(process.pid, signal.SIGKILL)
    done = wait(pool, job["id"])
    assert done["status"] == "succeeded" and done["attempts"] == 2, done
    with pool.app.state.sessions() as session:
        assert session.query(Library).filter_by(job_id=job["id"]).count() == 1


def test_a_job_with_no_data_fails_with_the_reason(wait, pool):
    r = pool.post("/v1/jobs", json={"filter": {"operator": "nobody"}})
    done = wait(pool, r.json()["id"])
    assert done["status"] == "failed" and "no extraction matches" in done["error"]
    assert done["attempts"] == 1


@pytest.mark.parametrize(("body", "field"), [
    ({"params": {"l_seg": 1}}, "params.l_seg"),
    ({"params": {"m_sim": "big"}}, "params"),
    ({"params": {"q": 2}}, "params.q"),
    ({"params": {"channels": ["qq"]}}, "params"),
    ({"params": {"wobble": 1}}, "params.wobble"),
    ({"params": {"representation": "phase"}}, "params.representation"),
    ({"filter": {"successful": "maybe"}}, "filter.successful"),
])
def test_bad_job_parameters_are_named(wait, pool, body, field):
    before = pool.get("/v1/jobs").json()["total"]
    r = pool.post("/v1/jobs", json=body)
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["field"].startswith(field), r.json()
    assert pool.get("/v1/jobs").json()["total"] == before


def test_job_idempotency_and_unknown_ids(wait, pool):
    headers = {"Idempotency-Key": "job-key-1"}
    body = {"params": {"n_bootstrap": 0, "q": 0.4}, "filter": {"operator": "nobody"}}
    a = pool.post("/v1/jobs", json=body, headers=headers).json()
    b = pool.post("/v1/jobs", json=body, headers=headers).json()
    assert a["id"] == b["id"]
    other = pool.post("/v1/jobs", json={**body, "params": {"q": 0.3}}, headers=headers)
    assert other.status_code == 409
    assert pool.get("/v1/jobs/nope").status_code == 404
    assert pool.post("/v1/jobs/nope/cancel").status_code == 404


def test_the_channel_names_of_the_api_are_the_librarys():
    from typing import get_args

    from mdssb import CHANNELS
    from service.jobs.params import Channel

    assert list(get_args(Channel)) == list(CHANNELS)


def test_the_representations_of_the_api_are_the_librarys():
    from typing import get_args

    from mdssb import REPRESENTATIONS
    from service.jobs.params import JobParams, Representation

    assert get_args(Representation) == REPRESENTATIONS
    assert JobParams().representation == "shape"
    # A job stored before the choice existed runs as the paper's.
    assert JobParams.model_validate({"l_seg": 100}).representation == "shape"


def test_a_job_of_another_representation_runs_to_a_library_that_loads(wait, pool):
    # One job process: each representation's fit, storage and serving, through the job's
    # own compute path, is in tests/service/api/test_representations.py.
    import json

    from mdssb import MDSSB
    from mdssb._represent import representation_rows

    job = submit(pool, representation="spectrum+level")
    assert job["params"]["representation"] == "spectrum+level"
    done = wait(pool, job["id"])
    assert done["status"] == "succeeded", done
    with pool.app.state.sessions() as session:
        library = session.get(Library, done["library_id"])
        assert library.params["representation"] == "spectrum+level"
        model = MDSSB.from_dict(json.loads(library.model))
    assert model.representation == "spectrum+level" and model.level_scale_ is not None
    assert model.clusters_.shape[1] == representation_rows(model.l_seg, "spectrum+level")
    assert model.primitives_ and model.primitives_[0].mean_curve.shape[1] == 3
    served = pool.get(f"/v1/libraries/{done['library_id']}").json()
    assert served["params"]["representation"] == "spectrum+level"


def test_progress_keeps_the_end_of_every_stage_and_stops_a_superseded_job(client):
    # `client` has migrated its database; this job row is claimed by hand.
    sessions = client.app.state.sessions
    with sessions.begin() as session:
        job = Job(params={}, filter={}, status="running", claim="test-claim")
        session.add(job)
        session.flush()
        job_id = job.id

    def stored() -> float:
        with sessions() as session:
            return session.get(Job, job_id).progress

    progress = progress_writer(sessions, job_id, "test-claim")
    progress(0.3)
    progress(0.45)  # within half a second of the last write: not worth a write
    assert stored() == 0.3
    progress(PREPROCESSED)  # the end of a stage is written however soon it comes
    assert stored() == PREPROCESSED
    with sessions.begin() as session:
        session.get(Job, job_id).status = "cancelled"
    with pytest.raises(Superseded):
        progress(FITTED)
