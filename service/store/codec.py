"""How stored sample arrays are kept: little-endian float64 bytes, lossless."""

from __future__ import annotations

import numpy as np


def encode_array(a: np.ndarray) -> bytes:
    """Bytes of an array as little-endian float64, row-major: the storage format.

    Parameters
    ----------
    a : ndarray, 1-D or 2-D
        Float values; float16 and float32 widen to float64 exactly.

    Raises
    ------
    ValueError
        For a non-float dtype (converting integers or longer floats could round) or
        more than two dimensions.
    """
    a = np.asarray(a)
    if a.dtype.kind != "f" or a.dtype.itemsize > 8:
        raise ValueError(f"encode_array: expected a float array, got dtype {a.dtype}")
    if a.ndim not in (1, 2):
        raise ValueError(f"encode_array: expected a 1-D or 2-D array, got shape {a.shape}")
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


def decode_array(b: bytes, width: int, n: int | None = None) -> np.ndarray:
    """The array :func:`encode_array` stored.

    Parameters
    ----------
    b : bytes-like
        Little-endian float64 values.
    width : int
        Values per row; ``1`` gives a 1-D array (as for ``t``), more a (T, width) one.
    n : int, optional
        Expected number of rows, checked when given.

    Returns
    -------
    ndarray
        A new, writable, native-endian float64 array.

    Raises
    ------
    ValueError
        When the byte length is not a whole number of rows, or not ``n`` rows.
    """
    if not isinstance(width, int) or isinstance(width, bool) or width < 1:
        raise ValueError(f"decode_array: width must be a positive integer, got {width!r}")
    size = memoryview(b).nbytes
    row = 8 * width
    if size % row:
        raise ValueError(
            f"decode_array: {size} bytes is not a whole number of rows of {width} float64"
        )
    if n is not None and size != n * row:
        raise ValueError(f"decode_array: {size} bytes hold {size // row} rows, expected {n}")
    out = np.frombuffer(b, dtype="<f8").astype(np.float64)
    return out if width == 1 else out.reshape(-1, width)
