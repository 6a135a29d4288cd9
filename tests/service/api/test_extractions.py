import io
import json

import numpy as np
import pytest

from mdssb import preprocess, synthetic

CSV_COLUMNS = "t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,tx,ty,tz"


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(21, seed=7, duration_s=12)


def body_of(e, **changes):
    body = e.to_dict()
    body.update(changes)
    return body


def count(client):
    return client.get("/v1/extractions").json()["total"]


def test_upload_json_then_read_it_back_losslessly(client, recording):
    r = client.post("/v1/extractions", json=body_of(recording))
    assert r.status_code == 201, r.text
    meta = r.json()
    assert meta["tooth"] == 21 and meta["group"] == "incisor" and meta["jaw"] == "upper"
    assert meta["n_samples"] == len(recording.t)
    assert meta["duration_s"] == pytest.approx(recording.t[-1] - recording.t[0])
    assert client.get(f"/v1/extractions/{meta['id']}").json() == meta
    samples = client.get(f"/v1/extractions/{meta['id']}/samples").json()
    np.testing.assert_array_equal(samples["t"], recording.t)
    np.testing.assert_array_equal(samples["force"], recording.force)
    # Quaternions are stored normalised (to the last bit of the division).
    q = recording.quaternion / np.linalg.norm(recording.quaternion, axis=1)[:, None]
    np.testing.assert_allclose(samples["quaternion"], q, rtol=0, atol=4e-16)
    npz = np.load(io.BytesIO(client.get(f"/v1/extractions/{meta['id']}/samples",
                                        params={"format": "npz"}).content))
    np.testing.assert_array_equal(npz["position"], recording.position)


def test_features_are_the_librarys_preprocessing(client, recording):
    meta = client.post("/v1/extractions", json=body_of(recording)).json()
    out = client.get(f"/v1/extractions/{meta['id']}/features").json()
    assert out["channels"] == ["rx", "ry", "rz"]
    np.testing.assert_allclose(out["values"], preprocess(recording), rtol=0, atol=1e-12)
    wrench = client.get(f"/v1/extractions/{meta['id']}/features",
                        params={"channels": "fz,tz"}).json()
    assert np.shape(wrench["values"]) == (len(out["values"]), 2)
    r = client.get(f"/v1/extractions/{meta['id']}/features", params={"channels": "qq"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "channels"


def test_csv_and_npz_uploads(client, recording):
    e = recording
    rows = np.column_stack([e.t, e.position, e.quaternion, e.force, e.torque])
    text = CSV_COLUMNS + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in rows)
    params = {"tooth": 46, "operator": "surgeon-b", "operator_level": "expert",
              "successful": "true", "specimen": "jaw-02"}
    r = client.post("/v1/extractions", content=text.encode(), params=params,
                    headers={"content-type": "text/csv"})
    assert r.status_code == 201, r.text
    assert r.json()["group"] == "molar" and r.json()["operator"] == "surgeon-b"
    got = client.get(f"/v1/extractions/{r.json()['id']}/samples").json()
    np.testing.assert_array_equal(got["torque"], e.torque)
    buffer = io.BytesIO()
    np.savez(buffer, t=e.t, position=e.position, quaternion=e.quaternion, force=e.force,
             torque=e.torque)
    r = client.post("/v1/extractions", content=buffer.getvalue(), params=params,
                    headers={"content-type": "application/x-npz"})
    assert r.status_code == 201, r.text
    got = client.get(f"/v1/extractions/{r.json()['id']}/samples").json()
    np.testing.assert_array_equal(got["t"], e.t)


@pytest.mark.parametrize("cells", [13, 15])
def test_csv_rows_all_of_another_width_than_the_header_are_refused(client, recording, cells):
    e = recording
    rows = np.column_stack([e.t, e.position, e.quaternion, e.force, e.torque,
                            np.ones(len(e.t))])[:, :cells]
    text = CSV_COLUMNS + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in rows)
    params = {"tooth": 46, "operator": "surgeon-b", "operator_level": "expert",
              "successful": "true"}
    before = count(client)
    r = client.post("/v1/extractions", content=text.encode(), params=params,
                    headers={"content-type": "text/csv"})
    assert r.status_code == 422, r.text
    assert r.json()["errors"] == [{"field": "body", "detail": f"line 2 (sample 0) has {cells} "
                                   "cells; the header has 14"}]
    assert count(client) == before


def test_list_filters_and_pagination(client, recording):
    before = count(client)
    ids = []
    for tooth, level, ok in ((11, "expert", True), (36, "expert", False), (13, "student", True)):
        ids.append(client.post("/v1/extractions", json=body_of(
            recording, tooth=tooth, operator_level=level, successful=ok,
            operator="filter-test")).json()["id"])
    assert count(client) == before + 3
    page = client.get("/v1/extractions", params={"operator": "filter-test"}).json()
    assert page["total"] == 3 and [i["id"] for i in page["items"]] == ids
    molars = client.get("/v1/extractions", params={"operator": "filter-test", "group": "molar"})
    assert [i["tooth"] for i in molars.json()["items"]] == [36]
    experts = client.get("/v1/extractions", params={"operator": "filter-test", "level": "expert",
                                                    "successful": True}).json()
    assert [i["id"] for i in experts["items"]] == ids[:1]
    lower = client.get("/v1/extractions", params={"operator": "filter-test", "jaw": "lower"})
    assert lower.json()["total"] == 1
    second = client.get("/v1/extractions", params={"operator": "filter-test", "limit": 1,
                                                   "offset": 1}).json()
    assert second["total"] == 3 and [i["id"] for i in second["items"]] == ids[1:2]
    by_tooth = client.get("/v1/extractions", params={"operator": "filter-test", "tooth": 13})
    assert by_tooth.json()["items"][0]["operator_level"] == "student"


def test_delete(client, recording):
    meta = client.post("/v1/extractions", json=body_of(recording)).json()
    assert client.delete(f"/v1/extractions/{meta['id']}").status_code == 204
    assert client.get(f"/v1/extractions/{meta['id']}").status_code == 404
    assert client.get(f"/v1/extractions/{meta['id']}/samples").status_code == 404
    assert client.delete(f"/v1/extractions/{meta['id']}").status_code == 404


def test_idempotency_key_makes_a_retry_safe(client, recording):
    before = count(client)
    headers = {"Idempotency-Key": "upload-abc-123"}
    first = client.post("/v1/extractions", json=body_of(recording), headers=headers)
    again = client.post("/v1/extractions", json=body_of(recording), headers=headers)
    assert first.status_code == again.status_code == 201
    assert first.json() == again.json()
    assert again.headers.get("idempotent-replayed") == "true"
    assert count(client) == before + 1
    other = client.post("/v1/extractions", json=body_of(recording, tooth=11), headers=headers)
    assert other.status_code == 409
    assert other.headers["content-type"] == "application/problem+json"
    assert count(client) == before + 1


def test_a_key_whose_extraction_was_deleted_stores_it_again(client, recording):
    headers = {"Idempotency-Key": "upload-deleted-then-resent"}
    first = client.post("/v1/extractions", json=body_of(recording), headers=headers).json()
    assert client.delete(f"/v1/extractions/{first['id']}").status_code == 204
    again = client.post("/v1/extractions", json=body_of(recording), headers=headers)
    assert again.status_code == 201 and again.headers.get("idempotent-replayed") is None
    assert again.json()["id"] != first["id"]
    assert client.get(f"/v1/extractions/{again.json()['id']}").status_code == 200
    replayed = client.post("/v1/extractions", json=body_of(recording), headers=headers)
    assert replayed.json()["id"] == again.json()["id"]


def _bad_bodies(e):
    good = e.to_dict()
    s = good["samples"]

    def with_samples(**changes):
        return {**good, "samples": {**s, **changes}}

    t_dec = list(s["t"])
    t_dec[5], t_dec[6] = t_dec[6], t_dec[5]
    t_rep = list(s["t"])
    t_rep[6] = t_rep[5]
    zero_q = [list(q) for q in s["quaternion"]]
    zero_q[3] = [0, 0, 0, 0]
    nan_text = json.dumps(good).replace(str(s["t"][4]), "NaN", 1)
    inf_text = json.dumps(good).replace(str(s["force"][2][0]), "Infinity", 1)
    return [
        ("unknown FDI code", {**good, "tooth": 19}, "tooth"),
        ("malformed FDI code", {**good, "tooth": "ab"}, "tooth"),
        ("unknown level", {**good, "operator_level": "master"}, "operator_level"),
        ("NaN", nan_text, "samples.t"),
        ("infinity", inf_text, "samples.force"),
        ("decreasing time", with_samples(t=t_dec), "samples.t"),
        ("repeated time", with_samples(t=t_rep), "samples.t"),
        ("mismatched lengths", with_samples(position=s["position"][:-3]), "samples.position"),
        ("zero quaternion", with_samples(quaternion=zero_q), "samples.quaternion"),
        ("3-value quaternion", with_samples(quaternion=[q[:3] for q in s["quaternion"]]),
         "samples.quaternion"),
        ("strings for numbers", with_samples(t=[str(x) for x in s["t"]]), "samples.t"),
        ("empty samples", with_samples(t=[], position=[], quaternion=[], force=[], torque=[]),
         "samples.t"),
        ("missing samples", {k: v for k, v in good.items() if k != "samples"}, "samples"),
        ("truncated body", json.dumps(good)[:500], "body"),
        ("not JSON", b"\x00\xffgarbage", "body"),
        ("array body", [1, 2, 3], "body"),
    ]


@pytest.mark.parametrize("case", range(16))
def test_bad_input_is_refused_and_nothing_is_stored(client, recording, case):
    name, body, field = _bad_bodies(recording)[case]
    before = count(client)
    if isinstance(body, bytes | str):
        r = client.post("/v1/extractions", content=body,
                        headers={"content-type": "application/json"})
    else:
        r = client.post("/v1/extractions", json=body)
    assert 400 <= r.status_code < 500, (name, r.status_code, r.text)
    assert r.headers["content-type"] == "application/problem+json", name
    problem = r.json()
    assert problem["status"] == r.status_code
    assert problem["errors"] and problem["errors"][0]["field"].startswith(field), (name, problem)
    assert count(client) == before


def test_a_repeated_key_is_refused_naming_it(client, recording):
    # The fast JSON parser keeps the last of repeated keys; the service must not.
    before = count(client)
    text = json.dumps(body_of(recording))
    for doubled, field in ((text.replace("{", '{"tooth": 21, ', 1), "tooth"),
                           (text.replace('"samples": {', '"samples": {"t": [0.0], ', 1),
                            "samples.t")):
        r = client.post("/v1/extractions", content=doubled,
                        headers={"content-type": "application/json"})
        assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
        assert r.json()["errors"] == [{"field": field, "detail": "key given more than once"}]
    assert count(client) == before


def test_oversized_body_unknown_id_and_content_type(client, settings):
    before = count(client)
    r = client.post("/v1/extractions", content=b"x" * (settings.max_body_bytes + 1),
                    headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.headers["content-type"] == "application/problem+json"
    r = client.post("/v1/extractions", content=b"a,b", headers={"content-type": "image/png"})
    assert r.status_code == 415
    assert r.json()["errors"][0]["field"] == "Content-Type"
    # Without a Content-Type a body is not read as JSON, not even a JSON one.
    body = json.dumps(body_of(synthetic.extraction(21, seed=4, duration_s=6.0))).encode()
    for headers in ({"content-type": ""}, {}):
        r = client.post("/v1/extractions", content=body, headers=headers)
        assert r.status_code == 415, r.text
        assert r.json()["errors"] == [{"field": "Content-Type", "detail": "missing; send "
                                       "application/json, text/csv, application/x-npz or "
                                       "application/x-mcap"}]
    r = client.get("/v1/extractions/does-not-exist")
    assert r.status_code == 404 and "does-not-exist" in r.json()["detail"]
    assert count(client) == before
