"""Libraries of every segment representation through the service: stored, loaded, served,
drawn, labelling new extractions and a live session (docs/api.md, job parameters).

A representation is one more value in JSON columns, so this module runs on SQLite only;
real jobs of each representation run in tests/service/jobs/test_jobs.py and the sweep
axis in test_sweeps.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import insert_library, upload, wait_until

from mdssb import MDSSB, synthetic
from mdssb._represent import representation_rows
from service.jobs.compute import build_library, chunk_features
from service.jobs.params import JobFilter, JobParams
from service.store import queries
from service.store.engine import transaction
from service.tools.rig import Rig, rows_of

PNG = b"\x89PNG\r\n\x1a\n"
OTHERS = ("spectrum", "shape+level", "spectrum+level")


@pytest.fixture(scope="module")
def database_url(tmp_path_factory):
    return f"sqlite:///{tmp_path_factory.mktemp('db') / 'mdssb.db'}"


@pytest.fixture(scope="module")
def uploaded(client):
    """8 synthetic expert extractions: their ids, recordings and default features."""
    ids = [upload(client, json.dumps(e.to_dict()))["id"]
           for e in synthetic.library(8, seed=21)]
    with transaction(client.app.state.sessions, read_only=True) as session:
        recordings = queries.recordings(session, ids)
    return {"ids": ids, "recordings": recordings,
            "features": chunk_features(recordings, JobParams())}


def store(client, uploaded, **params) -> tuple[str, dict]:
    """A library of the uploads as a finished job stores it: its id and fields."""
    params = JobParams(n_bootstrap=0, **params)
    fields = build_library(uploaded["recordings"], params)
    return insert_library(client, fields, params,
                          JobFilter(ids=uploaded["ids"]).model_dump()), fields


def windows_of(e, l_seg=100, fs=100.0) -> int:
    return (int(np.floor((e.t[-1] - e.t[0]) * fs + 1e-9)) + 1) // l_seg


@pytest.mark.parametrize("representation", OTHERS)
def test_a_library_of_each_representation_round_trips_and_is_served_and_drawn(
        client, uploaded, representation):
    library_id, fields = store(client, uploaded, representation=representation)
    assert fields["params"]["representation"] == representation
    # Loaded as the service loads it, it labels its training extractions as it was fitted.
    model = MDSSB.from_dict(json.loads(fields["model"]))
    assert model.representation == representation
    assert model.clusters_.shape[1:] == (representation_rows(100, representation), 3)
    assert (model.level_scale_ is not None) == representation.endswith("+level")
    for got, stored in zip(model.predict(uploaded["features"]), model.segment_labels_,
                           strict=True):
        np.testing.assert_array_equal(got, stored)
    again = MDSSB.from_json(model.to_json())
    np.testing.assert_array_equal(again.clusters_, model.clusters_)

    out = client.get(f"/v1/libraries/{library_id}").json()
    assert out["params"] == fields["params"]
    assert out["n_clusters"] == len(model.clusters_) and out["primitives"]
    for p in out["primitives"]:  # primitives stay in the time domain, one column a channel
        assert np.shape(p["mean_curve"])[1] == 3 and p["instances"]
    listed = {i["id"]: i for i in client.get("/v1/libraries").json()["items"]}
    assert listed[library_id]["params"]["representation"] == representation

    # The primitives' figures draw time-domain curves, the same code for every
    # representation: the (costly) library figure is drawn for one.
    for name in ("segmentation-0",) + (("library",) if representation == "spectrum" else ()):
        figure = client.get(f"/v1/libraries/{library_id}/figures/{name}")
        assert figure.status_code == 200, (name, figure.text)
        assert figure.content.startswith(PNG)

    new = synthetic.extraction(21, seed=77, duration_s=5.0)
    new_id = upload(client, json.dumps(new.to_dict()))["id"]
    labels = client.get(f"/v1/libraries/{library_id}/extractions/{new_id}/labels").json()
    assert labels["source"] == "predicted"
    assert len(labels["segment_labels"]) == labels["n_samples"] // 100 > 0


def test_a_library_stored_before_the_choice_reads_as_shape(client, uploaded):
    params = JobParams(n_bootstrap=0)
    fields = build_library(uploaded["recordings"], params)
    fields["params"] = {k: v for k, v in fields["params"].items() if k != "representation"}
    model = json.loads(fields["model"])
    del model["params"]["representation"], model["level_scale"]
    fields["model"] = json.dumps(model)
    library_id = insert_library(client, fields, params, {})
    out = client.get(f"/v1/libraries/{library_id}").json()
    assert out["params"] == {**fields["params"], "representation": "shape"}
    listed = {i["id"]: i for i in client.get("/v1/libraries").json()["items"]}
    assert listed[library_id]["params"]["representation"] == "shape"


def test_a_live_session_is_labelled_with_a_spectrum_library(client, uploaded):
    library_id, _ = store(client, uploaded, representation="spectrum")
    rig = Rig(client.get("/v1/live").json()["endpoints"][0])
    try:
        s = client.post("/v1/sessions", json={"library_id": library_id, "tooth": 11,
                                              "student": "student-spectrum"}).json()
        rig.listen(s["id"])
        e = synthetic.extraction(11, seed=7, duration_s=10.0)
        rows = rows_of(e)
        rig.stream(s["id"], rows, batch=20, speed=0)
        wait_until(lambda: client.get(f"/v1/sessions/{s['id']}").json()["counts"]["stored"]
                   == len(rows))
        ended = client.post(f"/v1/sessions/{s['id']}/end")
        assert ended.status_code == 200, ended.text
        assert rig.wait_for(s["id"], "ended")
        published = [ev["cluster"] for _, ev in rig.events(s["id"]) if ev["type"] == "segment"]
    finally:
        rig.close()
    live = ended.json()["labels"]["segment_labels"]
    assert len(live) == windows_of(e) and published == live
    assert max(live) >= 0  # the spectrum clusters recognise the movement
    # The library labels the same recording in batch; live agrees on >= 95%.
    promoted = client.post(f"/v1/sessions/{s['id']}/promote", json={"successful": True})
    assert promoted.status_code == 201, promoted.text
    batch = client.get(f"/v1/libraries/{library_id}/extractions/"
                       f"{promoted.json()['id']}/labels").json()["segment_labels"]
    assert np.mean(np.asarray(live) == np.asarray(batch[:len(live)])) >= 0.95
