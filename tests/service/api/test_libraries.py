"""The libraries API (docs/api.md), on a library built from uploads without the job pool."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
from support import insert_library, upload

from mdssb import synthetic
from service.jobs.compute import build_library
from service.jobs.params import JobFilter, JobParams
from service.store import queries
from service.store.engine import transaction

PROBLEM = "application/problem+json"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@functools.cache
def _uploads() -> tuple[list, list[str]]:
    """The synthetic recordings and their JSON bodies, made once for both backends."""
    recordings = synthetic.library(12, seed=4)
    return recordings, [json.dumps(e.to_dict()) for e in recordings]


@pytest.fixture(scope="module")
def built(client):
    """12 uploaded expert extractions and a library of them, stored like a finished job."""
    recordings, bodies = _uploads()
    ids = [upload(client, body)["id"] for body in bodies]
    params, filter = JobParams(n_bootstrap=2), JobFilter().model_dump()
    with transaction(client.app.state.sessions) as session:
        chosen = queries.matching_extraction_ids(session, filter)
        fields = build_library(queries.recordings(session, chosen), params)
    assert chosen == ids
    library_id = insert_library(client, fields, params, filter)
    job_id = client.get(f"/v1/libraries/{library_id}").json()["job_id"]
    return {"id": library_id, "job_id": job_id, "fields": fields, "recordings": recordings,
            "extraction_ids": ids, "model": json.loads(fields["model"])}


def _is_problem(r, status: int, field: str):
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == PROBLEM
    body = r.json()
    assert body["status"] == status and body["errors"][0]["field"] == field, body
    return body


def test_list_and_pagination(client, built):
    # A second library (a copy whose stability report holds NaN, as with n_bootstrap=0).
    fields = dict(built["fields"])
    model = json.loads(fields["model"])
    model["stability"]["bootstrap_ari_mean"] = float("nan")
    fields["model"] = json.dumps(model)
    second = insert_library(client, fields, JobParams(n_bootstrap=0), {})
    built["second"] = second

    page = client.get("/v1/libraries").json()
    assert page["total"] == 2 and [i["id"] for i in page["items"]] == [built["id"], second]
    item = page["items"][0]
    assert set(item) == {"id", "job_id", "created_at", "params", "n_extractions",
                         "n_primitives", "m_sim", "kinds"}
    assert item["job_id"] == built["job_id"] and item["n_extractions"] == 12
    assert item["params"]["n_bootstrap"] == 2 and item["params"]["l_seg"] == 100
    assert item["m_sim"] == built["model"]["m_sim_"]
    assert item["kinds"] == [p["kind"] for p in built["model"]["primitives"]]
    assert item["n_primitives"] == len(item["kinds"]) > 0
    assert set(item["kinds"]) <= {"twist", "rock", "compound"}
    one = client.get("/v1/libraries", params={"limit": 1, "offset": 1}).json()
    assert one["total"] == 2 and [i["id"] for i in one["items"]] == [second]
    assert client.get("/v1/libraries", params={"offset": 5}).json() == {"items": [],
                                                                         "total": 2}
    _is_problem(client.get("/v1/libraries", params={"limit": 0}), 422, "limit")
    # Non-finite numbers of the stored model come out as null, not as a 500.
    detail = client.get(f"/v1/libraries/{second}")
    assert detail.status_code == 200, detail.text
    assert detail.json()["stability"]["bootstrap_ari_mean"] is None


def test_detail(client, built):
    out = client.get(f"/v1/libraries/{built['id']}").json()
    model, ids = built["model"], built["extraction_ids"]
    assert out["id"] == built["id"] and out["job_id"] == built["job_id"]
    assert out["extraction_ids"] == ids
    assert out["groups"] == [e.group for e in built["recordings"]]
    assert out["channels"] == ["rx", "ry", "rz"] and out["m_sim"] == model["m_sim_"]
    assert out["n_clusters"] == len(model["clusters"]) == len(out["cluster_sizes"])
    assert out["preprocessing"]["channels"] == ["rx", "ry", "rz"]
    assert {"neighbour_ari", "bootstrap_ari_mean"} <= set(out["stability"])
    assert out["params"] == built["fields"]["params"] and out["created_at"]
    assert len(out["primitives"]) == len(model["primitives"])
    # Teacher-facing words: anatomical channel names, primitives named by kind and order.
    assert out["channel_labels"]["rz"] == "twisting (about the long axis)"
    assert out["channel_labels"]["rx"].startswith("rocking bucco-lingually")
    kinds = [p["kind"] for p in out["primitives"]]
    words = {"compound": "rock+twist"}
    assert [p["name"] for p in out["primitives"]] == [
        f"{words.get(k, k)} {kinds[:i + 1].count(k)}" for i, k in enumerate(kinds)]
    # 12 recordings, 3 of them canines at most: thin evidence is said.
    codes = {w["code"] for w in out["warnings"]}
    assert "few_in_group" in codes and "few_extractions" not in codes
    assert all(w["message"] for w in out["warnings"])
    for p, stored in zip(out["primitives"], model["primitives"], strict=True):
        assert set(p) == {"id", "name", "labels", "kind", "length", "n_instances",
                          "duration_s", "energy_share", "mean_curve", "spread", "instances"}
        assert p["id"] == stored["id"] and p["labels"] == stored["labels"]
        assert p["length"] == len(p["labels"]) and p["kind"] == stored["kind"]
        assert p["n_instances"] == len(p["instances"]) == len(stored["instances"]) > 0
        curve = np.asarray(p["mean_curve"])
        assert curve.ndim == 2 and curve.shape[1] == 3 and curve.shape == np.shape(p["spread"])
        np.testing.assert_array_equal(curve, stored["mean_curve"])
        assert sum(p["energy_share"].values()) == pytest.approx(1.0)
        assert p["duration_s"]["min"] <= p["duration_s"]["median"] <= p["duration_s"]["max"]
        for inst, raw in zip(p["instances"], stored["instances"], strict=True):
            assert inst["extraction_id"] == ids[raw["extraction"]]
            assert inst["extraction_index"] == raw["extraction"]
            assert 0 <= inst["start"] < inst["end"] <= model["n_samples"][raw["extraction"]]
            assert (inst["start"], inst["end"]) == (raw["start"], raw["end"])


def test_prevalence_occurrence_fourier(client, built):
    base = f"/v1/libraries/{built['id']}"
    groups = ["incisor", "canine", "premolar", "molar"]
    n = len(built["model"]["primitives"])
    prev = client.get(f"{base}/prevalence").json()
    assert prev == built["fields"]["prevalence"]
    assert prev["groups"] == groups and prev["primitives"] == list(range(n))
    values, low, high = (np.asarray(prev[k]) for k in ("values", "ci_low", "ci_high"))
    assert values.shape == low.shape == high.shape == (len(groups), n)
    assert np.all(low <= values + 1e-12) and np.all(values <= high + 1e-12)
    assert np.all(values >= 0) and np.all(values.sum(axis=1) <= 1 + 1e-9)
    assert prev["confidence"] == 0.95 and sum(prev["n_extractions"]) == 12
    # What no primitive explains completes each group, with its interval.
    np.testing.assert_allclose(values.sum(axis=1) + prev["unexplained"], 1.0)
    assert np.all(np.asarray(prev["unexplained_ci_low"]) <= np.asarray(prev["unexplained"])
                  + 1e-12)
    # And by movement: the primitives of one kind together.
    moves = prev["by_movement"]
    kinds = [p["kind"] for p in built["model"]["primitives"]]
    assert set(moves["movements"]) == set(kinds) and moves["groups"] == groups
    for m, kind in enumerate(moves["movements"]):
        np.testing.assert_allclose(
            np.asarray(moves["values"])[:, m],
            values[:, [k for k, x in enumerate(kinds) if x == kind]].sum(axis=1))
    np.testing.assert_allclose(moves["unexplained"], prev["unexplained"])
    occ = client.get(f"{base}/occurrence").json()
    assert occ == built["fields"]["occurrence"] and occ["groups"] == groups
    np.testing.assert_allclose(occ["unexplained"], prev["unexplained"])
    assert np.shape(occ["values"]) == np.shape(occ["counts"]) == (n, len(groups))
    np.testing.assert_allclose(np.sum(occ["values"], axis=1), 1.0)
    four = client.get(f"{base}/fourier").json()
    assert four["groups"] == groups and four["channels"] == ["rx", "ry", "rz"]
    grid = len(four["frequency_hz"])
    assert np.shape(four["density"]) == np.shape(four["magnitude"]) == (4, 3, grid)
    assert np.shape(four["peak_hz"]) == (4, 3)
    for table in ("prevalence", "occurrence", "fourier"):
        _is_problem(client.get(f"/v1/libraries/nope/{table}"), 404, "library_id")


def _check_labels(out, l_seg: int = 100):
    assert out["l_seg"] == l_seg
    assert len(out["segment_labels"]) == out["n_samples"] // l_seg
    end = 0
    for span in out["primitive_spans"]:
        assert set(span) == {"primitive", "start", "end"}
        assert end <= span["start"] < span["end"] <= out["n_samples"]
        assert span["start"] % l_seg == 0
        end = span["end"]


def test_labels_of_a_training_extraction_are_the_stored_ones(client, built):
    model = built["model"]
    for k in (0, 7):
        eid = built["extraction_ids"][k]
        out = client.get(f"/v1/libraries/{built['id']}/extractions/{eid}/labels").json()
        assert out["source"] == "training" and out["extraction_id"] == eid
        assert out["segment_labels"] == model["segment_labels"][k]
        assert out["n_samples"] == model["n_samples"][k]
        _check_labels(out)
        spans = sorted((i["start"], i["end"], p["id"]) for p in model["primitives"]
                       for i in p["instances"] if i["extraction"] == k)
        assert [(s["start"], s["end"], s["primitive"]) for s in out["primitive_spans"]] == spans


def test_labels_of_new_extractions_are_predicted(client, built):
    base = f"/v1/libraries/{built['id']}/extractions"
    new = synthetic.extraction(36, seed=99, duration_s=30)
    meta = client.post("/v1/extractions", json=new.to_dict()).json()
    out = client.get(f"{base}/{meta['id']}/labels").json()
    assert out["source"] == "predicted" and out["library_id"] == built["id"]
    assert abs(out["n_samples"] - meta["n_samples"]) <= 2
    _check_labels(out)
    n_clusters = len(built["model"]["clusters"])
    assert all(-1 <= label < n_clusters for label in out["segment_labels"])
    # A copy of a training extraction, stored anew, is labelled as the fit labelled it.
    copy = upload(client, _uploads()[1][3])
    again = client.get(f"{base}/{copy['id']}/labels").json()
    trained = client.get(f"{base}/{built['extraction_ids'][3]}/labels").json()
    assert again["source"] == "predicted" and trained["source"] == "training"
    assert again["segment_labels"] == trained["segment_labels"]
    assert again["primitive_spans"] == trained["primitive_spans"]


def test_labels_of_unknown_ids(client, built):
    eid = built["extraction_ids"][0]
    body = _is_problem(client.get(f"/v1/libraries/nope/extractions/{eid}/labels"), 404,
                       "library_id")
    assert "nope" in body["detail"]
    body = _is_problem(client.get(f"/v1/libraries/{built['id']}/extractions/nope/labels"),
                       404, "extraction_id")
    assert "nope" in body["detail"]
    _is_problem(client.get("/v1/libraries/nope"), 404, "library_id")


@pytest.mark.parametrize("path, params, media", [
    ("prevalence.png", {}, "image/png"),
    ("occurrence", {"format": "svg"}, "image/svg+xml"),
    ("primitive-0.svg", {}, "image/svg+xml"),
    ("segmentation-2.png", {"format": "png"}, "image/png"),
    ("fourier", {}, "image/png"),
    ("library.svg", {}, "image/svg+xml"),
])
def test_figures(client, built, path, params, media):
    r = client.get(f"/v1/libraries/{built['id']}/figures/{path}", params=params)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith(media)
    if media == "image/png":
        assert r.content.startswith(PNG_MAGIC) and len(r.content) > 10_000
    else:
        text = r.content.decode()
        assert text.lstrip().startswith("<?xml") and "<svg" in text and "</svg>" in text


def test_figure_names_and_formats(client, built):
    base = f"/v1/libraries/{built['id']}/figures"
    body = _is_problem(client.get(f"{base}/histogram.png"), 404, "name")
    for name in ("library", "occurrence", "prevalence", "fourier", "primitive-<id>",
                 "segmentation-<index> (index in 0..11)"):
        assert name in body["detail"]
    _is_problem(client.get(f"{base}/segmentation-12"), 404, "name")
    n = len(built["model"]["primitives"])
    _is_problem(client.get(f"{base}/primitive-{n}.svg"), 404, "name")
    _is_problem(client.get(f"{base}/prevalence.jpg"), 422, "name")
    _is_problem(client.get(f"{base}/prevalence", params={"format": "gif"}), 422, "format")
    # The name's suffix decides over ?format=.
    both = client.get(f"{base}/prevalence.png", params={"format": "svg"})
    assert both.status_code == 200 and both.headers["content-type"].startswith("image/png")
    _is_problem(client.get("/v1/libraries/nope/figures/prevalence.png"), 404, "library_id")


def test_openapi_describes_the_libraries(client):
    doc = client.get("/openapi.json").json()
    paths = doc["paths"]
    for path in ("/v1/libraries", "/v1/libraries/{library_id}",
                 "/v1/libraries/{library_id}/prevalence",
                 "/v1/libraries/{library_id}/occurrence", "/v1/libraries/{library_id}/fourier",
                 "/v1/libraries/{library_id}/extractions/{extraction_id}/labels",
                 "/v1/libraries/{library_id}/figures/{name}"):
        assert set(paths[path]) == {"get"}, path
        assert "404" in paths[path]["get"]["responses"]
    figure = paths["/v1/libraries/{library_id}/figures/{name}"]["get"]["responses"]["200"]
    assert {"image/png", "image/svg+xml"} <= set(figure["content"])
    schemas = doc["components"]["schemas"]
    assert {"LibraryOut", "LibrarySummary", "PrevalenceTable", "ExtractionLabels"} <= set(
        schemas)
    assert "primitives" in schemas["LibraryOut"]["properties"]


def test_tokens_are_required_when_configured(client, built):
    app = client.app
    original = app.state.settings
    app.state.settings = type(original)(**{**original.model_dump(), "tokens": "student:s3cret"})
    try:
        r = client.get(f"/v1/libraries/{built['id']}/prevalence")
        assert r.status_code == 401 and r.headers["content-type"] == PROBLEM
        r = client.get(f"/v1/libraries/{built['id']}/prevalence",
                       headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 200
    finally:
        app.state.settings = original


def test_a_deleted_training_extraction(client, built):
    # Runs last: it deletes one of the library's extractions.
    eid = built["extraction_ids"][5]
    assert client.delete(f"/v1/extractions/{eid}").status_code == 204
    out = client.get(f"/v1/libraries/{built['id']}/extractions/{eid}/labels").json()
    assert out["source"] == "training"
    assert out["segment_labels"] == built["model"]["segment_labels"][5]
    _is_problem(client.get(f"/v1/libraries/{built['id']}/figures/segmentation-5.png"), 409,
                "name")
