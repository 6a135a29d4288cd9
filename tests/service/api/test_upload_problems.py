"""POST /v1/extractions names every problem of an upload in one answer (issue 13)."""

from __future__ import annotations

import io
import json

import numpy as np

from mdssb import synthetic

PROBLEM = "application/problem+json"


def problem_fields(r) -> list[str]:
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == PROBLEM
    return [e["field"] for e in r.json()["errors"]]


def recording():
    return synthetic.extraction(21, seed=8, duration_s=5.0)


def test_a_json_upload_with_three_problems_names_all_three(client):
    before = client.get("/v1/extractions").json()["total"]
    body = recording().to_dict()
    body["tooth"], body["operator_level"] = 19, "guru"
    del body["operator"]
    r = client.post("/v1/extractions", json=body)
    assert problem_fields(r) == ["tooth", "operator", "operator_level"]
    assert "operator: required" in r.json()["detail"]
    assert client.get("/v1/extractions").json()["total"] == before


def test_a_csv_upload_names_its_query_and_its_header_problems(client):
    e = recording()
    table = np.column_stack([e.t, e.position, e.quaternion, e.force, e.torque])
    text = "t,px,py,pz,qw,qx,qy,qz,fx,fy,fx,tx,ty,tz\n" + "\n".join(
        ",".join(repr(float(v)) for v in row) for row in table)
    r = client.post("/v1/extractions", content=text, headers={"content-type": "text/csv"},
                    params={"tooth": 19, "operator": "a", "operator_level": "guru",
                            "successful": "true", "tooth_frame": "{not json"})
    assert problem_fields(r) == ["tooth", "operator_level", "tooth_frame", "header",
                                 "samples.force"]


def test_an_npz_upload_names_its_metadata_and_its_array_problems(client):
    e = recording()
    buffer = io.BytesIO()
    np.savez(buffer, t=e.t, position=e.position[:, :2], quaternion=e.quaternion,
             force=e.force, metadata=np.array(json.dumps({"tooth": 21, "successful": 1})))
    r = client.post("/v1/extractions", content=buffer.getvalue(),
                    headers={"content-type": "application/x-npz"},
                    params={"operator_level": "expert"})
    assert problem_fields(r) == ["samples.position", "samples.torque", "operator",
                                 "successful"]
