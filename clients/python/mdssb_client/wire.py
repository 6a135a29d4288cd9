"""The live sample format ``mdssb.sample.v1``.

Little-endian rows of 15 float64 values, 120 bytes a row, any number of rows a message:
``seq, t, px, py, pz, qw, qx, qy, qz, fx, fy, fz, tx, ty, tz`` (seconds, metres, a
``w, x, y, z`` quaternion, newtons, newton metres). Works with numpy arrays, and without
numpy through `struct`.
"""

from __future__ import annotations

import numbers
import struct

from ._encode import numpy

FORMAT = "mdssb.sample.v1"
COLUMNS = ("seq", "t", "px", "py", "pz", "qw", "qx", "qy", "qz",
           "fx", "fy", "fz", "tx", "ty", "tz")
ROW_FLOATS = 15
ROW_BYTES = 8 * ROW_FLOATS
_WIDTHS = (("position", 3), ("quaternion", 4), ("force", 3), ("torque", 3))


def _is_scalar(t) -> bool:
    return isinstance(t, numbers.Real) or getattr(t, "ndim", None) == 0


def encode(first_seq: int, t, position, quaternion, force, torque) -> bytes:
    """``mdssb.sample.v1`` rows numbered from ``first_seq``.

    Parameters
    ----------
    first_seq : int
        The sequence number of the first row.
    t : float or sequence of float
        One sample's time, or the times of several.
    position, quaternion, force, torque : sequence
        One sample's vectors (3, 4, 3, 3 values), or one row of them per time.

    Returns
    -------
    bytes
        ``120 * n`` bytes.

    Raises
    ------
    ValueError
        When a vector has the wrong width or the columns disagree in length.
    """
    columns = {"position": position, "quaternion": quaternion, "force": force,
               "torque": torque}
    if _is_scalar(t):
        t = [t]
        columns = {name: [value] for name, value in columns.items()}
    np = numpy()
    if np is not None:
        return _encode_numpy(np, first_seq, t, columns)
    return _encode_struct(first_seq, t, columns)


def _encode_struct(first_seq: int, t, columns: dict) -> bytes:
    n = len(t)
    flat: list[float] = []
    rows = {name: list(columns[name]) for name, _ in _WIDTHS}
    for name, _ in _WIDTHS:
        if len(rows[name]) != n:
            raise ValueError(f"{name} has {len(rows[name])} rows but t has {n}")
    for i in range(n):
        flat.append(float(first_seq + i))
        flat.append(float(t[i]))
        for name, width in _WIDTHS:
            row = rows[name][i]
            if len(row) != width:
                raise ValueError(f"{name}[{i}] has {len(row)} values, expected {width}")
            flat.extend(float(v) for v in row)
    return struct.pack(f"<{len(flat)}d", *flat)


def _encode_numpy(np, first_seq: int, t, columns: dict) -> bytes:
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    parts = [np.arange(first_seq, first_seq + len(t), dtype=np.float64), t]
    for name, width in _WIDTHS:
        value = np.asarray(columns[name], dtype=np.float64)
        if value.ndim != 2 or value.shape[1] != width:
            raise ValueError(f"{name} must be {width} values per sample, got shape "
                             f"{value.shape}")
        if len(value) != len(t):
            raise ValueError(f"{name} has {len(value)} rows but t has {len(t)}")
        parts.append(value)
    return np.column_stack(parts).astype("<f8", copy=False).tobytes()


def decode(payload: bytes) -> list[tuple[float, ...]]:
    """The rows of a payload, each a tuple of 15 floats."""
    if len(payload) % ROW_BYTES:
        raise ValueError(f"{len(payload)} bytes is not a whole number of {ROW_BYTES}-byte rows")
    values = struct.unpack(f"<{len(payload) // 8}d", payload)
    return [values[i:i + ROW_FLOATS] for i in range(0, len(values), ROW_FLOATS)]
