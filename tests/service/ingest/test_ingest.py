"""Upload parsing (service.ingest): the three readers, round trips and bad inputs."""

import copy
import io
import json
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mdssb import SAMPLE_ARRAYS, preprocess, synthetic
from service.ingest import (
    CSV_COLUMNS,
    METADATA_KEYS,
    UploadError,
    json_reader,
    metadata_fields,
    parse_csv,
    parse_json,
    parse_npz,
    rules,
)

QUERY = {"tooth": "21", "operator": "surgeon-a", "operator_level": "expert",
         "successful": "true", "specimen": "jaw-09"}


@pytest.fixture(scope="module")
def extraction():
    return synthetic.extraction(21, seed=0)


@pytest.fixture(scope="module")
def full(extraction):
    return extraction.to_dict()


def small_copy(full):
    """A 200-sample copy of the body, cheap to break in the bad-input cases."""
    body = copy.deepcopy({k: v for k, v in full.items() if k != "samples"})
    body["samples"] = {k: copy.deepcopy(v[:200]) for k, v in full["samples"].items()}
    return body


@pytest.fixture
def small(full):
    return small_copy(full)


def bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def assert_same_arrays(upload, extraction):
    for name in SAMPLE_ARRAYS:
        got, want = getattr(upload, name), getattr(extraction, name)
        assert got.dtype == np.float64 and got.shape == want.shape, name
        assert bits(got) == bits(want), name


def to_csv(samples, columns=tuple(CSV_COLUMNS), newline="\n") -> bytes:
    table = {}
    for name, (array, j) in CSV_COLUMNS.items():
        values = np.asarray(samples[array], dtype=np.float64)
        table[name] = values if array == "t" else values[:, j]
    cols = [table[c.lower()] for c in columns]
    rows = [",".join(columns)]
    rows += [",".join(repr(float(col[i])) for col in cols) for i in range(len(table["t"]))]
    return (newline.join(rows) + newline).encode()


def _edit_line(text, number, edit):
    lines = text.split("\n")
    lines[number - 1] = edit(lines[number - 1])
    return "\n".join(lines)


def to_npz(samples, compressed=False, **extra) -> bytes:
    buf = io.BytesIO()
    save = np.savez_compressed if compressed else np.savez
    save(buf, **{k: np.asarray(v, dtype=np.float64) for k, v in samples.items()}, **extra)
    return buf.getvalue()


def field_of(call, *args) -> UploadError:
    with pytest.raises(UploadError) as info:
        call(*args)
    return info.value


# ------------------------------------------------------------------------- round trips


def test_json_round_trip_is_bit_exact(extraction, full):
    upload = parse_json(json.dumps(full).encode())
    assert_same_arrays(upload, extraction)
    assert upload.tooth_frame == full["tooth_frame"]
    meta = upload.metadata()
    assert meta == {
        "tooth": 21, "group": "incisor", "jaw": "upper", "operator": "surgeon-a",
        "operator_level": "expert", "successful": True, "specimen": extraction.specimen,
        "notes": extraction.notes, "tooth_frame": full["tooth_frame"],
        "n_samples": len(extraction.t), "duration_s": extraction.duration_s,
    }
    json.dumps(meta)  # JSON-ready as it is
    assert all(getattr(upload, k).flags.c_contiguous for k in SAMPLE_ARRAYS)


def test_json_accepts_str_and_integers(small):
    small["samples"]["t"] = [1000 + i / 100 for i in range(200)]
    small["samples"]["t"][0] = 1000
    small["samples"]["position"] = [[0, 1, 2]] * 200
    upload = parse_json(json.dumps(small))
    assert upload.t.dtype == np.float64 and upload.t[0] == 1000.0
    assert upload.position[3].tolist() == [0.0, 1.0, 2.0]


def test_the_library_preprocesses_an_upload_like_the_extraction(extraction, full):
    upload = parse_json(json.dumps(full).encode())
    assert np.array_equal(preprocess(upload), preprocess(extraction))


def test_csv_round_trip_is_bit_exact_in_any_column_order(extraction, full):
    upload = parse_csv(to_csv(full["samples"]), QUERY)
    assert_same_arrays(upload, extraction)
    assert upload.successful is True and upload.tooth == 21 and upload.tooth_frame is None
    shuffled = ("QZ", "tx", "t", "fy", "px", "qw", "pz", "tz", "qx", "fx", "py", "qy",
                "fz", "ty")
    upload = parse_csv(to_csv(full["samples"], shuffled, newline="\r\n"), QUERY)
    assert_same_arrays(upload, extraction)


def test_csv_takes_utf8_bom_blank_lines_and_tooth_frame_as_json(small):
    body = b"\xef\xbb\xbf" + to_csv(small["samples"]).replace(b"\n", b"\n\n", 3)
    query = {**QUERY, "successful": "false", "tooth_frame": json.dumps(small["tooth_frame"]),
             "notes": "first try"}
    upload = parse_csv(body, query)
    assert upload.n_samples == 200 and upload.successful is False
    assert upload.tooth_frame == small["tooth_frame"] and upload.notes == "first try"


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_round_trip_is_bit_exact(extraction, full, compressed):
    upload = parse_npz(to_npz(full["samples"], compressed), QUERY)
    assert_same_arrays(upload, extraction)


def test_npz_embedded_metadata_loses_to_the_query(small):
    embedded = {k: small[k] for k in METADATA_KEYS}
    body = to_npz(small["samples"], metadata=np.array(json.dumps(embedded)))
    upload = parse_npz(body, {"operator": "surgeon-b"})
    assert upload.operator == "surgeon-b" and upload.specimen == small["specimen"]
    assert upload.tooth_frame == small["tooth_frame"] and upload.successful is True


def test_npz_converts_other_real_dtypes(small):
    samples = {k: np.asarray(v) for k, v in small["samples"].items()}
    samples["force"] = samples["force"].astype(np.float32)
    samples["t"] = samples["t"].astype(">f8")
    upload = parse_npz(to_npz(samples), QUERY)
    assert upload.force.dtype == np.float64 and upload.t.dtype == np.dtype(np.float64)
    assert bits(upload.t) == bits(small["samples"]["t"])
    assert np.array_equal(upload.force, samples["force"].astype(np.float64))


def test_only_quaternions_off_unit_are_normalised(small):
    small["samples"]["quaternion"][7] = [2.0, 0.0, 0.0, 0.0]
    small["samples"]["quaternion"][8] = [0.6, 0.0, 0.0, 0.6]
    upload = parse_json(json.dumps(small))
    assert upload.quaternion[7].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert np.isclose(np.linalg.norm(upload.quaternion[8]), 1.0, rtol=0, atol=1e-15)
    rest = np.delete(np.arange(200), [7, 8])
    assert bits(upload.quaternion[rest]) == bits(np.asarray(small["samples"]["quaternion"])[rest])


def test_upload_error_shape_and_pickling():
    error = UploadError("samples.t", "sample 3: not finite")
    assert isinstance(error, ValueError) and str(error) == "samples.t: sample 3: not finite"
    assert error.to_dict() == {"field": "samples.t", "detail": "sample 3: not finite"}
    back = pickle.loads(pickle.dumps(error))
    assert (back.field, back.detail, str(back)) == (error.field, error.detail, str(error))


# ------------------------------------------------------------------------ bad JSON bodies


def _set(path, value):
    def change(body):
        *parents, last = path
        node = body
        for key in parents:
            node = node[key]
        node[last] = value
    return change


def _delete(*path):
    def change(body):
        node = body
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return change


def _ms(body):
    body["samples"]["t"] = [v * 1000.0 for v in body["samples"]["t"]]


def _ragged(body):
    body["samples"]["position"][4] = body["samples"]["position"][4][:2]


def _three_value_quaternion(body):
    body["samples"]["quaternion"][9] = body["samples"]["quaternion"][9][:3]


def _repeat_t(body):
    body["samples"]["t"][6] = body["samples"]["t"][5]


def _decrease_t(body):
    t = body["samples"]["t"]
    t[10], t[11] = t[11], t[10]


def _short_force(body):
    del body["samples"]["force"][-1]


def _empty(body):
    body["samples"] = {k: [] for k in SAMPLE_ARRAYS}


BAD_JSON = {
    # name: (change, expected field, a fragment of the detail)
    "unknown FDI code 19": (_set(["tooth"], 19), "tooth", "position 9"),
    "malformed FDI code": (_set(["tooth"], "ab"), "tooth", "not an FDI code"),
    "tooth as boolean": (_set(["tooth"], True), "tooth", "FDI"),
    "unknown level": (_set(["operator_level"], "master"), "operator_level", "'master'"),
    "successful as string": (_set(["successful"], "true"), "successful", "'true'"),
    "successful as number": (_set(["successful"], 1), "successful", "true or false"),
    "operator empty": (_set(["operator"], "  "), "operator", "empty"),
    "operator too long": (_set(["operator"], "x" * 201), "operator", "200"),
    "operator not a string": (_set(["operator"], 7), "operator", "string"),
    "notes too long": (_set(["notes"], "x" * 10_001), "notes", "10000"),
    "missing operator": (_delete("operator"), "operator", "required"),
    "unknown top-level key": (_set(["colour"], "red"), "colour", "unknown field"),
    "unknown samples key": (_set(["samples", "rx"], [0.0]), "samples.rx", "unknown"),
    "tooth_frame short": (_set(["tooth_frame", "position"], [0.0, 1.0]),
                          "tooth_frame.position", "expected 3"),
    "tooth_frame zero quaternion": (_set(["tooth_frame", "quaternion"], [0, 0, 0, 0]),
                                    "tooth_frame.quaternion", "norm"),
    "tooth_frame not an object": (_set(["tooth_frame"], [1, 2]), "tooth_frame", "object"),
    "missing samples": (_delete("samples"), "samples", "required"),
    "samples not an object": (_set(["samples"], [1, 2]), "samples", "object"),
    "missing t": (_delete("samples", "t"), "samples.t", "required"),
    "missing force": (_delete("samples", "force"), "samples.force", "required"),
    "null torque": (_set(["samples", "torque"], None), "samples.torque", "list"),
    "NaN token": (_set(["samples", "position", 5, 1], float("nan")), "samples.position",
                  "sample 5, value 1: NaN is not valid JSON"),
    "Infinity token": (_set(["samples", "t", 3], float("inf")), "samples.t",
                       "sample 3: Infinity"),
    "-Infinity in tooth_frame": (_set(["tooth_frame", "position", 0], -float("inf")),
                                 "tooth_frame.position", "-Infinity"),
    "string for a number": (_set(["samples", "position", 2, 0], "1.0"), "samples.position",
                            "sample 2, value 0: '1.0' is a string"),
    "string for a time": (_set(["samples", "t", 4], "0.04"), "samples.t", "sample 4"),
    "boolean for a number": (_set(["samples", "torque", 8, 2], True), "samples.torque",
                             "sample 8, value 2: true is a boolean"),
    "boolean for a time": (_set(["samples", "t", 0], False), "samples.t",
                           "sample 0: false is a boolean"),
    "booleans only": (_set(["samples", "quaternion", 0], [True] * 4), "samples.quaternion",
                      "sample 0, value 0: true"),
    "null for a number": (_set(["samples", "force", 1, 1], None), "samples.force",
                          "sample 1, value 1: null"),
    "huge integer": (_set(["samples", "t", 2], 10**400), "samples.t", "sample 2"),
    "row not a list": (_set(["samples", "position", 6], 0.5), "samples.position", "sample 6"),
    "ragged position rows": (_ragged, "samples.position", "sample 4 has 2 values"),
    "3-value quaternion": (_three_value_quaternion, "samples.quaternion",
                           "sample 9 has 3 values; expected 4"),
    "zero quaternion": (_set(["samples", "quaternion", 12], [0, 0, 0, 0]),
                        "samples.quaternion", "sample 12"),
    "decreasing t": (_decrease_t, "samples.t", "t[11]"),
    "repeated t": (_repeat_t, "samples.t", "t[6]"),
    "t in milliseconds": (_ms, "samples.t", "milliseconds"),
    "mismatched lengths": (_short_force, "samples.force", "199 rows but t has 200"),
    "empty samples": (_empty, "samples.t", "no samples"),
}


@pytest.mark.parametrize("case", BAD_JSON)
def test_bad_json_names_the_field(small, case):
    change, field, fragment = BAD_JSON[case]
    change(small)
    error = field_of(parse_json, json.dumps(small).encode())
    assert error.field == field
    assert fragment in error.detail


@pytest.mark.parametrize(
    ("body", "fragment"),
    [(b'{"tooth": 21, "samples": {"t": [0.0, 0.01', "not valid JSON"),  # truncated
     (b"\x89PNG\r\n\x1a\n\x00\x00", "not"),  # non-JSON bytes
     (b"", "not valid JSON"),
     (b"[1, 2, 3]", "expected a JSON object, got a list"),
     (b'"text"', "expected a JSON object"),
     (b"\xff\xfe{", "not"),
     (b"[" * 100_000 + b"]" * 100_000, "nested too deeply")],
    ids=["truncated", "binary", "empty", "array", "string", "bad-utf8", "deep"],
)
def test_unreadable_bodies_name_the_body(body, fragment):
    error = field_of(parse_json, body)
    assert error.field == "body" and fragment in error.detail


def test_a_number_beyond_float64_is_not_finite(small):
    small["samples"]["force"][3][0] = "<big>"
    text = json.dumps(small).replace('"<big>"', "1e400")  # parses to inf
    error = field_of(parse_json, text)
    assert error.field == "samples.force" and "sample 3 is not finite" in error.detail


def test_a_repeated_key_is_named(small):
    text = json.dumps(small)
    error = field_of(parse_json, text.replace('{"tooth": 21,', '{"tooth": 21, "tooth": 22,'))
    assert error.field == "tooth" and "more than once" in error.detail
    error = field_of(parse_json, text.replace('"samples": {', '"samples": {"t": [], '))
    assert error.field == "samples.t" and "more than once" in error.detail


def test_too_many_samples(small, monkeypatch):
    monkeypatch.setattr(rules, "MAX_SAMPLES", 150)
    for call, body, meta in ((parse_json, json.dumps(small), None),
                             (parse_csv, to_csv(small["samples"]), QUERY),
                             (parse_npz, to_npz(small["samples"]), QUERY)):
        error = field_of(call, body, *([meta] if meta else []))
        assert error.field == "samples.t" and "150" in error.detail, call
    monkeypatch.setattr(rules, "MAX_SAMPLES", 200)
    assert parse_json(json.dumps(small)).n_samples == 200


# ----------------------------------------------------------------------- the JSON fast path


def detailed(body):
    """``parse_json`` by Python's json alone: the path that gives every error."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(json_reader, "_fast_json", lambda body: None)
        return parse_json(body)


def detailed_error(body) -> UploadError:
    return field_of(detailed, body)


def assert_same_upload(got, want):
    assert got.metadata() == want.metadata()
    assert_same_arrays(got, want)


def _text(body: dict, values: dict[str, str]) -> str:
    """``body`` as JSON with each placeholder string replaced by raw JSON text."""
    text = json.dumps(body)
    for placeholder, raw in values.items():
        text = text.replace(json.dumps(placeholder), raw)
    return text


def test_the_fast_path_reads_a_paper_scale_body_as_the_detailed_path_does(full):
    body = json.dumps(full).encode()
    fast = json_reader._fast_json(body)
    assert fast is not None
    assert_same_upload(fast, detailed(body))


def _integers(body):
    body["samples"]["t"] = [1000 + i / 100 for i in range(200)]
    body["samples"]["t"][0] = 1000
    body["samples"]["position"][0] = [0, -0, 2**70]
    body["samples"]["force"][1] = [-0.0, 0.0, -3]
    return json.dumps(body)


def _spellings(body):
    body["samples"]["position"][2] = ["<a>", "<b>", "<c>"]
    body["samples"]["force"][3] = ["<d>", "<e>", "<f>"]
    return _text(body, {"<a>": "1E-3", "<b>": "-0.100000000000000000000000001",
                        "<c>": "12345678901234567890123e-25", "<d>": "5e-324",
                        "<e>": "-1.7976931348623157e308", "<f>": "2.2250738585072011e-308"})


def _no_optional_keys(body):
    for key in ("specimen", "notes", "tooth_frame"):
        del body[key]
    return json.dumps(body)


def _null_optional_keys(body):
    return json.dumps({**body, "specimen": None, "notes": None, "tooth_frame": None})


def _escaped_key(body):
    return json.dumps(body).replace('"tooth":', '"t\\u006foth":', 1)


def _off_unit_quaternions(body):
    body["samples"]["quaternion"][:10] = [[2 * v for v in q] for q in
                                          body["samples"]["quaternion"][:10]]
    return json.dumps(body)


# name: (body as text, whether the fast path takes it)
VALID_JSON = {
    "integers, -0 and -0.0": (_integers, True),
    "other spellings of numbers": (_spellings, True),
    "indented, keys sorted": (lambda b: json.dumps(b, indent=2, sort_keys=True), True),
    "no optional keys": (_no_optional_keys, True),
    "optional keys null": (_null_optional_keys, True),
    "colons, quotes and non-ASCII in notes": (
        lambda b: json.dumps({**b, "notes": 'left: "loose"\nZahnärztin: ü'}), True),
    "an escaped key": (_escaped_key, True),
    "quaternions off unit": (_off_unit_quaternions, True),
    # Valid, but beyond what the fast path can vouch for: the detailed path reads them.
    "an escaped colon": (lambda b: json.dumps({**b, "notes": "<n>"}).replace(
        '"<n>"', '"a\\u003A b"'), False),
    "UTF-8 byte order mark": (lambda b: "\ufeff" + json.dumps(b), False),
    "UTF-16": (lambda b: json.dumps(b).encode("utf-16"), False),
}


@pytest.mark.parametrize("case", VALID_JSON)
def test_both_paths_store_the_same_bits(small, case):
    make, fast_path = VALID_JSON[case]
    body = make(small)
    body = body.encode("utf-8") if isinstance(body, str) else body
    assert (json_reader._fast_json(body) is not None) == fast_path
    want = detailed(body)
    assert_same_upload(parse_json(body), want)
    if isinstance(body, bytes) and not body.startswith(b"\xef\xbb\xbf") and fast_path:
        assert_same_upload(parse_json(body.decode()), want)  # str bodies too


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1,
                       max_size=30),
       spelling=st.sampled_from([repr, "{:.17e}".format, "{:.30e}".format, "{:.25g}".format]))
def test_any_finite_number_is_read_to_the_same_bits(full, values, spelling):
    small = small_copy(full)
    rows = small["samples"]["torque"]
    placeholders = {}
    for k, value in enumerate(values):
        rows[k // 3][k % 3] = f"<{k}>"
        placeholders[f"<{k}>"] = spelling(value)
    body = _text(small, placeholders).encode()
    fast = json_reader._fast_json(body)
    assert fast is not None
    assert_same_upload(fast, detailed(body))


def _bad_json_bodies(small):
    for name, (change, _, _) in BAD_JSON.items():
        body = copy.deepcopy(small)
        change(body)
        yield name, json.dumps(body).encode()


def test_the_fast_path_takes_no_bad_body_and_every_error_is_the_detailed_paths(small):
    bodies = [*_bad_json_bodies(small), ("1e400", json.dumps(small).replace(
        str(small["samples"]["force"][3][0]), "1e400", 1).encode())]
    for name, body in bodies:
        assert json_reader._fast_json(body) is None, name
        got, want = field_of(parse_json, body), detailed_error(body)
        assert (got.field, got.detail) == (want.field, want.detail), name


def _twice(text, where, key, value):
    """``text`` with ``"key": value`` inserted again right after ``where``."""
    assert where in text
    return text.replace(where, f'{where} "{key}": {value},', 1)


REPEATED_KEYS = {
    # name: (body text from the small body, the field named)
    "top level, same value": (
        lambda s, text: _twice(text, "{", "tooth", "21"), "tooth"),
    "optional key": (lambda s, text: _twice(text, "{", "notes", '"x"'), "notes"),
    "spelled with an escape": (
        lambda s, text: _twice(text, "{", "t\\u006foth", "21"), "tooth"),
    "in samples": (
        lambda s, text: _twice(text, '"samples": {', "t", json.dumps(s["samples"]["t"])),
        "samples.t"),
    "in the tooth frame": (
        lambda s, text: _twice(text, '"tooth_frame": {', "position", "[0, 0, 0]"),
        "tooth_frame.position"),
    "dropped value with colons": (
        lambda s, text: _twice(text, "{", "specimen", '"a:b:c"'), "specimen"),
    # One colon too few in the text (escaped) would make up for the repeat's extra one.
    "hidden by an escaped colon": (
        lambda s, text: _twice(text.replace(json.dumps(s["notes"]), '"x\\u003ay"'), "{",
                               "specimen", '"jaw-01"'), "specimen"),
}


@pytest.mark.parametrize("case", REPEATED_KEYS)
def test_a_repeated_key_is_refused_naming_it_on_both_paths(small, case):
    make, field = REPEATED_KEYS[case]
    body = make(small, json.dumps(small)).encode()
    assert json_reader._fast_json(body) is None
    error = field_of(parse_json, body)
    assert error.field == field and "more than once" in error.detail
    assert error.to_dict() == detailed_error(body).to_dict()


# ------------------------------------------------------------------------ bad CSV and npz


def test_csv_missing_column(small):
    columns = tuple(c for c in CSV_COLUMNS if c != "qz")
    error = field_of(parse_csv, to_csv(small["samples"], columns), QUERY)
    assert error.field == "samples.quaternion" and "'qz'" in error.detail


def test_csv_non_numeric_cell_names_line_sample_and_column(small):
    def bad_py(line):
        cells = line.split(",")
        cells[2] = "abc"
        return ",".join(cells)

    # Line 5 of the file holds sample 3: the header is line 1.
    error = field_of(parse_csv, _edit_line(to_csv(small["samples"]).decode(), 5, bad_py).encode(),
                     QUERY)
    assert error.field == "samples.position"
    assert error.detail == "line 5 (sample 3), column 'py': 'abc' is not a number"


def _every_row(text: str, edit) -> str:
    header, *rows = text.splitlines()
    return "\n".join([header, *(edit(row) if row else row for row in rows)]) + "\n"


@pytest.mark.parametrize(
    ("edit", "field", "fragment"),
    [(lambda s: s.replace("t,px", "t,colour,px", 1), "header", "'colour'"),
     (lambda s: s.replace(",tz", ",tz,extra", 1), "header", "'extra'"),
     (lambda s: s.replace("qw", "px", 1), "header", "repeated column 'px'"),
     (lambda s: s.split("\n", 1)[1], "header", "got numbers"),
     (lambda s: "", "header", "name the columns"),
     (lambda s: _edit_line(s, 3, lambda line: line + ",1.0"), "body",
      "line 3 (sample 1) has 15 cells; the header has 14"),
     (lambda s: s.split("\n", 1)[0] + "\n", "samples.t", "no samples"),
     (lambda s: _edit_line(s, 4, lambda line: line.rsplit(",", 1)[0]), "body",
      "line 4 (sample 2) has 13 cells"),
     # Every row one cell short, or one too many: as wide as each other, not as the header.
     (lambda s: _every_row(s, lambda line: line.rsplit(",", 1)[0]), "body",
      "line 2 (sample 0) has 13 cells; the header has 14"),
     (lambda s: _every_row(s, lambda line: line + ",1.0"), "body",
      "line 2 (sample 0) has 15 cells; the header has 14")],
    ids=["unknown", "extra", "repeated", "no-header", "empty", "wide-line", "no-rows",
         "narrow-line", "every-row-narrow", "every-row-wide"],
)
def test_bad_csv(small, edit, field, fragment):
    text = to_csv(small["samples"]).decode()
    error = field_of(parse_csv, edit(text).encode(), QUERY)
    assert error.field == field and fragment in error.detail


def test_csv_non_finite_cells_fail_the_recording_checks(small):
    def inf_time(line):
        return "inf" + line[line.index(","):]

    text = _edit_line(to_csv(small["samples"]).decode(), 4, inf_time)
    error = field_of(parse_csv, text.encode(), QUERY)
    assert error.field == "samples.t" and "sample 2" in error.detail


@pytest.mark.parametrize(
    ("query", "field"),
    [({**QUERY, "successful": "yes"}, "successful"),
     ({**QUERY, "tooth": "19"}, "tooth"),
     ({**QUERY, "tooth_frame": "{not json"}, "tooth_frame"),
     ({**QUERY, "format": "csv"}, "format"),
     ({k: v for k, v in QUERY.items() if k != "operator_level"}, "operator_level")],
)
def test_csv_query_metadata(small, query, field):
    assert field_of(parse_csv, to_csv(small["samples"]), query).field == field


def test_npz_missing_array(small):
    samples = {k: v for k, v in small["samples"].items() if k != "torque"}
    error = field_of(parse_npz, to_npz(samples), QUERY)
    assert error.field == "samples.torque" and "missing" in error.detail


def test_npz_object_array_is_refused_without_unpickling(small):
    samples = dict(small["samples"])
    samples["force"] = np.array([object()] * 200, dtype=object)
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) if k != "force" else v for k, v in samples.items()})
    error = field_of(parse_npz, buf.getvalue(), QUERY)
    assert error.field == "samples.force" and "pickle" in error.detail


@pytest.mark.parametrize(
    ("change", "field", "fragment"),
    [({"rx": np.zeros(200)}, "samples.rx", "unknown array"),
     ({"position": np.zeros((200, 2))}, "samples.position", "shape (T, 3)"),
     ({"t": np.zeros((200, 1))}, "samples.t", "shape (T,)"),
     ({"quaternion": np.ones((199, 4))}, "samples.quaternion", "199 rows"),
     ({"force": np.zeros((200, 3), dtype=bool)}, "samples.force", "not a real number"),
     ({"torque": np.zeros((200, 3), dtype=complex)}, "samples.torque", "not a real number"),
     ({"t": np.array(["a"] * 200)}, "samples.t", "not a real number"),
     ({"metadata": np.array([1, 2])}, "metadata", "JSON object"),
     ({"metadata": np.array("[1]")}, "metadata", "JSON object"),
     ({"metadata": np.array(json.dumps({"colour": 1}))}, "colour", "unknown")],
)
def test_bad_npz(small, change, field, fragment):
    samples = {k: np.asarray(v) for k, v in small["samples"].items()}
    samples.update(change)
    buf = io.BytesIO()
    np.savez(buf, **samples)
    error = field_of(parse_npz, buf.getvalue(), QUERY)
    assert error.field == field and fragment in error.detail


def test_npz_that_is_not_a_zip():
    assert field_of(parse_npz, b"PK\x03\x04 nope", QUERY).field == "body"
    buf = io.BytesIO()
    np.save(buf, np.zeros(3))  # a bare .npy, not an archive
    assert field_of(parse_npz, buf.getvalue(), QUERY).field == "body"


def test_npz_header_is_checked_before_decompressing(small, monkeypatch):
    # A compressed run of zeros is tiny on the wire; its header alone must stop it.
    monkeypatch.setattr(rules, "MAX_SAMPLES", 1000)
    samples = {k: np.asarray(v) for k, v in small["samples"].items()}
    samples["t"] = np.zeros(1_000_000)
    body = to_npz(samples, compressed=True)
    assert len(body) < 100_000
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("decompressed"))
    error = field_of(parse_npz, body, QUERY)
    assert error.field == "samples.t" and "1000000 samples" in error.detail


# ------------------------------------------------------------------------------ metadata


def test_metadata_fields_defaults_and_strict_types():
    meta = metadata_fields({"tooth": 46, "operator": " surgeon-b ", "operator_level": "student",
                            "successful": False, "notes": None})
    assert meta == {"tooth": 46, "operator": "surgeon-b", "operator_level": "student",
                    "successful": False, "specimen": "", "notes": "", "tooth_frame": None}
    with pytest.raises(UploadError) as info:
        metadata_fields({**QUERY})
    assert info.value.field == "successful"
    assert metadata_fields(QUERY, from_query=True)["successful"] is True
    with pytest.raises(UploadError) as info:
        metadata_fields({**QUERY, "tooth": "09"}, from_query=True)
    assert info.value.field == "tooth"
