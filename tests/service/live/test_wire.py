"""The live wire format: session keys, and mdssb.sample.v1 rows and JSON."""

import json

import numpy as np
import pytest

from mdssb import SAMPLE_ARRAYS
from service.live import wire


def row(seq, t=0.0):
    return [seq, t, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 0.01, 0.02, 0.03]


def as_json(r):
    return {"seq": r[0], "t": r[1], "position": r[2:5], "quaternion": r[5:9],
            "force": r[9:12], "torque": r[12:15]}


def test_binary_rows_round_trip():
    rows = np.array([row(0, 0.0), row(1, 0.01), row(2**40, 5.0)])
    payload = wire.encode_rows(rows)
    assert len(payload) == 3 * wire.ROW_BYTES
    decoded = wire.decode(payload)
    assert decoded.problems == [] and decoded.refused == 0
    np.testing.assert_array_equal(decoded.rows, rows)


@pytest.mark.parametrize("rows", [[], [1.0] * 14, np.zeros((2, 14))])
def test_encode_refuses_wrong_shapes(rows):
    with pytest.raises(ValueError, match="rows: expected shape"):
        wire.encode_rows(rows)


def test_json_object_and_list_are_read_like_binary():
    rows = [row(0, 0.0), row(1, 0.01)]
    one = wire.decode(json.dumps(as_json(rows[0])).encode())
    many = wire.decode(b"  \n" + json.dumps([as_json(r) for r in rows]).encode())
    np.testing.assert_array_equal(one.rows, [rows[0]])
    np.testing.assert_array_equal(many.rows, rows)


@pytest.mark.parametrize(("payload", "message"), [
    (b"", "empty message"),
    (b"\x00" * 119, "119 bytes is not a whole number of 120-byte mdssb.sample.v1 rows"),
    (b"\x00" * 128, "128 bytes"),
    (b"{not json", "not valid JSON"),
    (b"[\xff\xfe]", "not valid JSON"),
    (b"[" * 100_000, "not valid JSON"),
    (b"\x00" * (wire.MAX_PAYLOAD_BYTES + 120), "at most"),
])
def test_an_unreadable_payload_is_refused_whole_with_a_reason(payload, message):
    decoded = wire.decode(payload)
    assert decoded.rows.shape == (0, wire.ROW_WIDTH)
    assert decoded.refused == 1 and message in decoded.problems[0]


def test_bad_json_items_are_refused_and_the_good_ones_kept():
    good = as_json(row(3, 0.03))
    items = [
        good,
        "a string",
        {**good, "seq": True},
        {**good, "position": [0.1, 0.2]},
        {**good, "force": [1, "2", 3]},
        {k: v for k, v in good.items() if k != "torque"},
        {**good, "extra": 1},
        {**good, "seq": 4},
    ]
    decoded = wire.decode(json.dumps(items).encode())
    assert decoded.rows[:, 0].tolist() == [3.0, 4.0]
    assert decoded.refused == 6
    text = " | ".join(decoded.problems)
    for expected in ("samples[1]: expected an object", "samples[2].seq: expected a number",
                     "samples[3].position: expected 3 numbers",
                     "samples[4].force[1]: expected a number",
                     "samples[5]: missing keys ['torque']", "samples[6]: unknown keys ['extra']"):
        assert expected in text


def test_an_overflowing_quaternion_is_refused_not_passed_on():
    rows = np.array([row(0), row(1)])
    rows[1, 5:9] = [1e200, 0.0, 0.0, 0.0]  # finite values whose norm overflows
    assert not wire.all_usable(rows)
    good, problems = wire.check_rows(rows)
    assert good.tolist() == [True, False]
    assert problems == ["seq 1: quaternion has norm inf; a rotation needs a unit "
                        "quaternion (w, x, y, z)"]


def test_check_rows_names_the_seq_and_the_column():
    rows = np.array([row(0), row(1), row(2), row(-1), row(np.nan), row(5)])
    rows[1, 12] = np.inf
    rows[2, 5:9] = [0.1, 0.0, 0.0, 0.0]
    good, problems = wire.check_rows(rows)
    assert good.tolist() == [True, False, False, False, False, True]
    assert problems == [
        "seq 1: tx is not finite",
        "seq 2: quaternion has norm 0.1; a rotation needs a unit quaternion (w, x, y, z)",
        "seq: -1.0 is not a whole number >= 0",
        "seq: nan is not a whole number >= 0",
    ]


def test_a_sessions_keys_come_from_one_builder_and_read_back():
    keys = wire.keys("abc123")
    assert keys == {f"{channel}_key": wire.session_key("abc123", channel)
                    for channel in wire.KEY_KINDS}
    assert all(wire.session_of(key) == "abc123" for key in keys.values())
    assert wire.session_of(wire.SAMPLES_KEYS) == "*"
    with pytest.raises(ValueError, match="kind: 'events' is none of"):
        wire.session_key("abc123", "events")


@pytest.mark.parametrize("key", ["", "mdssb/sessions/abc", "mdssb/sessions/abc/events",
                                 "other/sessions/abc/samples", "mdssb/sessions/a/b/samples"])
def test_a_key_of_no_session_channel_names_no_session(key):
    assert wire.session_of(key) is None


def test_the_json_fields_fill_the_row_columns_in_order():
    assert 1 + sum(SAMPLE_ARRAYS.values()) == wire.ROW_WIDTH
    decoded = wire.decode(json.dumps(as_json(row(7, 0.07))).encode())
    np.testing.assert_array_equal(decoded.rows, [row(7, 0.07)])
