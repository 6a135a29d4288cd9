"""Every problem of an upload is reported at once, each naming its field (issue 13)."""

from __future__ import annotations

import copy
import io
import json
import pickle

import numpy as np
import pytest

from mdssb import synthetic
from service.ingest import (
    CSV_COLUMNS,
    UploadError,
    metadata_fields,
    parse_csv,
    parse_json,
    parse_npz,
)

QUERY = {"tooth": "21", "operator": "surgeon-a", "operator_level": "expert",
         "successful": "true"}


@pytest.fixture(scope="module")
def body():
    e = synthetic.extraction(21, seed=4, duration_s=5.0)
    return e.to_dict()


def fields(error: UploadError) -> list[str]:
    return [field for field, _ in error.errors]


def raised(call, *args) -> UploadError:
    with pytest.raises(UploadError) as info:
        call(*args)
    return info.value


def to_csv(samples, columns=tuple(CSV_COLUMNS)) -> bytes:
    table = {}
    for name, (array, j) in CSV_COLUMNS.items():
        values = np.asarray(samples[array], dtype=np.float64)
        table[name] = values if array == "t" else values[:, j]
    rows = [",".join(columns)]
    rows += [",".join(repr(float(table[c][i])) for c in columns)
             for i in range(len(table["t"]))]
    return ("\n".join(rows) + "\n").encode()


def test_the_issues_upload_names_all_three_problems(body):
    bad = copy.deepcopy(body)
    bad["tooth"], bad["operator_level"] = 19, "guru"
    del bad["operator"]
    error = raised(parse_json, json.dumps(bad).encode())
    assert fields(error) == ["tooth", "operator", "operator_level"]
    # The first problem is still .field and .detail, as one-problem callers read it.
    assert (error.field, error.detail) == error.errors[0]
    assert "position 9" in error.detail
    assert error.to_dicts()[1] == {"field": "operator", "detail": "required"}
    assert "; operator: required; operator_level: must be" in str(error)


def test_metadata_problems_and_array_problems_come_together(body):
    bad = copy.deepcopy(body)
    bad["successful"], bad["colour"] = "yes", "red"
    bad["samples"]["position"][3] = [0.0, "x", 0.0]
    bad["samples"]["torque"] = None
    error = raised(parse_json, json.dumps(bad).encode())
    assert fields(error) == ["colour", "successful", "samples.position", "samples.torque"]


def test_array_length_and_recording_problems_are_reported_with_the_metadata(body):
    bad = copy.deepcopy(body)
    bad["tooth"] = 56
    bad["samples"]["t"][5] = bad["samples"]["t"][4]  # not strictly increasing
    error = raised(parse_json, json.dumps(bad).encode())
    assert fields(error) == ["tooth", "samples.t"]
    bad["samples"]["force"] = bad["samples"]["force"][:-1]
    assert fields(raised(parse_json, json.dumps(bad).encode())) == ["tooth", "samples.force"]


def test_every_missing_key_is_named(body):
    error = raised(parse_json, json.dumps({"samples": body["samples"]}).encode())
    assert fields(error) == ["tooth", "operator", "operator_level", "successful"]
    assert raised(metadata_fields, {}).errors == [
        (key, "required") for key in ("tooth", "operator", "operator_level", "successful")]


def test_csv_query_problems_and_header_problems_come_together(body):
    query = {**QUERY, "tooth": "19", "operator_level": "guru", "tooth_frame": "{not json"}
    del query["operator"]
    text = to_csv(body["samples"]).replace(b"qz", b"qq", 1)
    error = raised(parse_csv, text, query)
    assert fields(error) == ["tooth", "operator", "operator_level", "tooth_frame", "header",
                             "samples.quaternion"]


def test_csv_cell_problems_are_reported_with_the_query_problems(body):
    text = to_csv(body["samples"]).decode().split("\n")
    text[3] = text[3].replace(text[3].split(",")[2], "abc", 1)
    error = raised(parse_csv, "\n".join(text).encode(), {**QUERY, "successful": "maybe"})
    assert fields(error) == ["successful", "samples.position"]
    assert "line 4" in error.errors[1][1]


def npz(samples, **extra) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in samples.items()}, **extra)
    return buffer.getvalue()


def test_npz_query_problems_and_array_problems_come_together(body):
    samples = {k: np.asarray(v, dtype=np.float64) for k, v in body["samples"].items()}
    samples["position"] = samples["position"][:, :2]
    del samples["torque"]
    samples["rx"] = np.zeros(3)
    error = raised(parse_npz, npz(samples), {"tooth": "19", "operator": "x",
                                             "operator_level": "expert", "successful": "no"})
    assert fields(error) == ["samples.rx", "samples.position", "samples.torque", "tooth",
                             "successful"]


def test_npz_embedded_metadata_problems_are_all_named(body):
    samples = {k: np.asarray(v, dtype=np.float64) for k, v in body["samples"].items()}
    meta = json.dumps({"tooth": 19, "operator_level": "guru", "successful": True})
    error = raised(parse_npz, npz(samples, metadata=np.array(meta)), {})
    assert fields(error) == ["tooth", "operator", "operator_level"]


def test_one_problem_reads_as_before_and_many_survive_pickling():
    one = UploadError("tooth", "not an FDI code")
    assert one.errors == [("tooth", "not an FDI code")] and str(one) == "tooth: not an FDI code"
    many = UploadError.of([("tooth", "a"), ("operator", "required")])
    back = pickle.loads(pickle.dumps(many))
    assert (back.field, back.detail, back.errors, str(back)) == (
        "tooth", "a", [("tooth", "a"), ("operator", "required")], "tooth: a; operator: required")
