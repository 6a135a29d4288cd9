"""The mdssb.sample.v1 encoder, with numpy and with struct alone."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mdssb_client import wire
from mdssb_client._encode import plain

from mdssb import synthetic
from service.tools.rig import rows_of


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(13, seed=2, duration_s=5)


def columns(e, lo, hi):
    return (e.t[lo:hi], e.position[lo:hi], e.quaternion[lo:hi], e.force[lo:hi],
            e.torque[lo:hi])


def test_rows_are_the_service_rigs_rows_bit_for_bit(recording):
    e = recording
    payload = wire.encode(0, *columns(e, 0, len(e.t)))
    assert len(payload) == wire.ROW_BYTES * len(e.t)
    assert payload == np.ascontiguousarray(rows_of(e), dtype="<f8").tobytes()
    rows = wire.decode(payload)
    assert rows[7][0] == 7.0 and rows[7][1] == e.t[7] and len(rows[7]) == wire.ROW_FLOATS


def test_struct_encodes_what_numpy_encodes(recording):
    e = recording
    lists = [plain(c) for c in columns(e, 100, 140)]
    with_numpy = wire.encode(100, *columns(e, 100, 140))
    assert wire._encode_struct(100, lists[0], dict(zip(
        ("position", "quaternion", "force", "torque"), lists[1:], strict=True))) == with_numpy
    one = wire.encode(5, float(e.t[5]), list(e.position[5]), list(e.quaternion[5]),
                      list(e.force[5]), list(e.torque[5]))
    assert one == struct.pack("<15d", 5.0, e.t[5], *e.position[5], *e.quaternion[5],
                              *e.force[5], *e.torque[5])


def test_bad_widths_are_refused_before_sending(recording):
    e = recording
    with pytest.raises(ValueError, match="quaternion must be 4 values"):
        wire.encode(0, e.t[:3], e.position[:3], e.quaternion[:3, :3], e.force[:3],
                    e.torque[:3])
    with pytest.raises(ValueError, match="force has 2 rows but t has 3"):
        wire.encode(0, e.t[:3], e.position[:3], e.quaternion[:3], e.force[:2], e.torque[:3])
    with pytest.raises(ValueError, match=r"torque\[1\] has 2 values"):
        wire._encode_struct(0, [0.0, 0.01], {"position": [[0, 0, 0]] * 2,
                                             "quaternion": [[1, 0, 0, 0]] * 2,
                                             "force": [[0, 0, 0]] * 2,
                                             "torque": [[0, 0, 0], [0, 0]]})
