"""The byte codec of stored sample arrays (service.store.codec): lossless, length-checked."""

import numpy as np
import pytest

from service.store.codec import decode_array, encode_array


@pytest.mark.parametrize("width", [1, 3, 4])
def test_encode_decode_is_bit_exact(width):
    rng = np.random.default_rng(0)
    a = rng.normal(size=(257, width)) * 10.0 ** rng.integers(-300, 300, size=(257, width))
    a.flat[:6] = [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324]
    a = a[:, 0] if width == 1 else a
    blob = encode_array(a)
    assert len(blob) == a.size * 8 and blob == a.astype("<f8").tobytes()
    back = decode_array(blob, width, n=257)
    assert back.shape == a.shape and back.dtype == np.float64 and back.flags.writeable
    assert back.tobytes() == a.tobytes()
    assert decode_array(encode_array(a.astype(">f8")), width).tobytes() == a.tobytes()


def test_decode_checks_the_byte_length():
    blob = encode_array(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="whole number of rows"):
        decode_array(blob[:-1], 3)
    with pytest.raises(ValueError, match="whole number of rows"):
        decode_array(blob, 5)
    with pytest.raises(ValueError, match="expected 5"):
        decode_array(blob, 3, n=5)
    with pytest.raises(ValueError, match="float"):
        encode_array(np.arange(3))
    assert decode_array(b"", 4).shape == (0, 4)
