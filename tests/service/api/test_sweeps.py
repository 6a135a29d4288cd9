"""Sweep jobs on the local pool: a grid scored, served as a table and a figure."""

from __future__ import annotations

import json

import psutil
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select
from support import wait_until

from mdssb import sweep, synthetic
from service.app import create_app
from service.jobs.compute import chunk_features
from service.jobs.params import JobParams
from service.settings import Settings
from service.store import queries
from service.store.models import Job, Library, Sweep

GRID = {"l_seg": [50, 100], "m_sim": ["auto", 0.001], "q": [0.5]}


@pytest.fixture(scope="module")
def pool(database_url, tmp_path_factory):
    settings = Settings(database_url=database_url, data_dir=tmp_path_factory.mktemp("sweeps"),
                        workers=1)
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        for e in synthetic.library(10, seed=13):
            body = e.to_dict()
            body["operator"] = "sweep-test"
            assert client.post("/v1/extractions", json=body).status_code == 201
        yield client


def submit(client, **body):
    answer = client.post("/v1/jobs", json={"filter": {"operator": "sweep-test"}, **body})
    assert answer.status_code == 202, answer.text
    return answer.json()


def test_a_sweep_job_scores_every_point_as_the_library_would(pool, wait):
    job = submit(pool, kind="sweep", params={"n_bootstrap": 2}, grid=GRID)
    # The grid as validated: the representation axis not given is the paper's.
    assert job["kind"] == "sweep" and job["grid"] == {**GRID, "representation": ["shape"]}
    done = wait(pool, job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert done["library_id"] is None and done["executor"] == "process"
    table = pool.get(f"/v1/sweeps/{done['sweep_id']}").json()
    assert table["job_id"] == job["id"] and table["grid"] == job["grid"]
    assert table["n_extractions"] == 10
    with pool.app.state.sessions() as session:
        ids = queries.matching_extraction_ids(session, {"operator": "sweep-test"})
        recordings = queries.recordings(session, ids)
        assert session.scalar(select(func.count()).select_from(Library)
                              .where(Library.job_id == job["id"])) == 0
    # The rows are what mdssb.sweep gives for the same features, in grid order (the
    # job ran its points on a process pool).
    expected = sweep(chunk_features(recordings, JobParams()), n_bootstrap=2, **GRID)
    assert table["rows"] == json.loads(json.dumps(expected))
    assert [(r["l_seg"], r["m_sim"]) for r in table["rows"]] == [
        (50, "auto"), (50, 0.001), (100, "auto"), (100, 0.001)]
    listing = pool.get("/v1/sweeps").json()
    assert done["sweep_id"] in [s["id"] for s in listing["items"]]


def test_an_axis_the_grid_leaves_out_tries_the_value_of_params(pool):
    job = submit(pool, kind="sweep", params={"representation": "spectrum", "q": 0.3,
                                             "m_sim": 0.002, "n_bootstrap": 0},
                 grid={"l_seg": [50, 100]})
    assert job["grid"] == {"l_seg": [50, 100], "m_sim": [0.002], "q": [0.3],
                           "representation": ["spectrum"]}
    assert pool.post(f"/v1/jobs/{job['id']}/cancel").status_code in (200, 202, 409)


def test_the_sweep_figure_comes_as_png_or_svg_with_rows_per_representation(pool, wait):
    grid = {"representation": ["shape", "spectrum"]}
    done = wait(pool, submit(pool, kind="sweep", params={"n_bootstrap": 0}, grid=grid)["id"])
    assert done["status"] == "succeeded", done["error"]
    table = pool.get(f"/v1/sweeps/{done['sweep_id']}").json()
    assert table["grid"] == {"l_seg": [100], "m_sim": ["auto"], "q": [0.5], **grid}
    assert [r["representation"] for r in table["rows"]] == ["shape", "spectrum"]
    with pool.app.state.sessions() as session:
        ids = queries.matching_extraction_ids(session, {"operator": "sweep-test"})
        features = chunk_features(queries.recordings(session, ids), JobParams())
    assert table["rows"] == json.loads(json.dumps(sweep(features, n_bootstrap=0, **grid)))
    png = pool.get(f"/v1/sweeps/{done['sweep_id']}/figures/scores")
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
    svg = pool.get(f"/v1/sweeps/{done['sweep_id']}/figures/scores?format=svg")
    assert svg.headers["content-type"] == "image/svg+xml" and b"<svg" in svg.content
    unknown = pool.get(f"/v1/sweeps/{done['sweep_id']}/figures/heatmap")
    assert unknown.status_code == 404 and "scores" in unknown.json()["detail"]


def test_a_sweep_stored_before_the_representation_axis_is_served_as_shape(pool):
    rows = [{"l_seg": 100, "m_sim": "auto", "q": 0.5, "m_sim_used": 0.01, "n_clusters": 3,
             "n_primitives": 1, "kinds": ["twist"], "explained": 0.5, "compactness": 0.3,
             "stability": None}]
    with pool.app.state.sessions.begin() as session:
        job = Job(kind="sweep", status="succeeded", params={}, filter={},
                  grid={"l_seg": [100], "m_sim": ["auto"], "q": [0.5]})
        session.add(job)
        session.flush()
        row = Sweep(job_id=job.id, params={}, grid=job.grid, extraction_ids=["x"], rows=rows)
        session.add(row)
        session.flush()
        sweep_id = row.id
    table = pool.get(f"/v1/sweeps/{sweep_id}")
    assert table.status_code == 200, table.text
    assert table.json()["rows"] == [{**rows[0], "representation": "shape"}]
    # The grid is served whole, with the axis that sweep ran with.
    assert table.json()["grid"]["representation"] == ["shape"]
    assert pool.get(f"/v1/jobs/{job.id}").json()["grid"]["representation"] == ["shape"]
    assert pool.get(f"/v1/sweeps/{sweep_id}/figures/scores").status_code == 200


@pytest.mark.parametrize("body, field", [
    ({"kind": "sweep"}, "grid"),
    ({"kind": "library", "grid": {"l_seg": [50]}}, "grid"),
    ({"kind": "sweep", "grid": {"l_seg": []}}, "l_seg"),
    ({"kind": "sweep", "grid": {"l_seg": [50, 50]}}, "l_seg"),
    ({"kind": "sweep", "grid": {"l_seg": [1]}}, "l_seg"),
    ({"kind": "sweep", "grid": {"m_sim": [-1.0]}}, "m_sim"),
    ({"kind": "sweep", "grid": {"m_sim": ["fast"]}}, "m_sim"),
    ({"kind": "sweep", "grid": {"q": [1.5]}}, "q"),
    ({"kind": "sweep", "grid": {"l_seg": list(range(10, 30)),
                                "q": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 0.0]}},
     "200"),
    ({"kind": "sweep", "grid": {"alpha": [1]}}, "alpha"),
    ({"kind": "sweep", "grid": {"representation": ["phase"]}}, "grid.representation[0]"),
    ({"kind": "sweep", "grid": {"representation": []}}, "grid.representation"),
    ({"kind": "sweep", "grid": {"representation": "shape"}}, "grid.representation"),
    ({"kind": "sweep", "grid": {"representation": ["shape", "shape"]}}, "representation"),
    ({"kind": "sweep", "grid": {"l_seg": list(range(10, 30)), "q": [0.1, 0.2, 0.3],
                                "representation": ["shape", "spectrum", "shape+level",
                                                   "spectrum+level"]}}, "240 points"),
    ({"kind": "sweep", "params": {"representation": "phase"}}, "params.representation"),
    ({"kind": "histogram"}, "kind"),
    ({"params": {"n_shards": 0}}, "n_shards"),
])
def test_a_bad_sweep_is_refused_naming_the_field_and_stores_nothing(pool, body, field):
    with pool.app.state.sessions() as session:
        before = session.scalar(select(func.count()).select_from(Job))
    answer = pool.post("/v1/jobs", json={"filter": {"operator": "sweep-test"}, **body})
    assert answer.status_code == 422, answer.text
    assert answer.headers["content-type"].startswith("application/problem+json")
    assert field in json.dumps(answer.json())
    with pool.app.state.sessions() as session:
        assert session.scalar(select(func.count()).select_from(Job)) == before


@pytest.mark.parametrize("body, field", [
    ({"params": {"representation": "phase"}}, "params.representation"),
    ({"kind": "sweep", "grid": {"representation": ["shape", "phase"]}},
     "grid.representation[1]"),
])
def test_an_unknown_representation_is_named_with_the_choices(pool, body, field):
    answer = pool.post("/v1/jobs", json={"filter": {"operator": "sweep-test"}, **body})
    assert answer.status_code == 422, answer.text
    assert answer.json()["errors"] == [{"field": field, "detail": (
        "Input should be 'shape', 'spectrum', 'shape+level' or 'spectrum+level'")}]


def test_unknown_sweeps_are_404(pool):
    assert pool.get("/v1/sweeps/nope").status_code == 404
    assert pool.get("/v1/sweeps/nope/figures/scores").status_code == 404


def test_a_cancelled_sweep_stops_its_pool_and_writes_no_sweep(pool, wait):
    job = submit(pool, kind="sweep", params={"n_bootstrap": 10},
                 grid={"l_seg": [40, 50, 60, 70], "q": [0.3, 0.5, 0.7]})
    # Preprocessing done (0.6): the points are computing on the job's process pool.
    wait_until(lambda: pool.get(f"/v1/jobs/{job['id']}").json()["progress"] >= 0.6,
               "the sweep's points to start", timeout=120)
    process, _ = pool.app.state.dispatcher.running[job["id"]]
    children = wait_until(lambda: psutil.Process(process.pid).children(),
                          "the sweep's pool processes", timeout=60)
    assert pool.post(f"/v1/jobs/{job['id']}/cancel").status_code == 200
    assert wait(pool, job["id"])["status"] == "cancelled"
    # The pool's processes leave with the job's process.
    wait_until(lambda: not any(c.is_running() and c.status() != psutil.STATUS_ZOMBIE
                               for c in children), "the pool processes to exit", timeout=30)
    with pool.app.state.sessions() as session:
        assert session.scalar(select(func.count()).select_from(Sweep)
                              .where(Sweep.job_id == job["id"])) == 0
