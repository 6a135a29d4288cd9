"""The live wire format (docs/live.md): session keys, and ``mdssb.sample.v1`` rows and JSON.

A message on ``mdssb/sessions/{id}/samples`` holds one or more samples, either as
little-endian rows of 15 float64 values (120 bytes a row)::

    seq, t, px, py, pz, qw, qx, qy, qz, fx, fy, fz, tx, ty, tz

or as JSON: one object ``{"seq", "t", "position", "quaternion", "force", "torque"}``
or a list of them. A payload whose first byte is ``{`` or ``[`` (after white space)
is JSON; a binary row starts with its ``seq``, whose first little-endian byte is 0
for every sequence number below 2**21 (and never an ASCII bracket below 2**32).

Decoding never raises on what a rig sends: it returns the rows it could read and
the reasons for what it could not, so one bad sample never costs the good ones.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from mdssb import SAMPLE_ARRAYS

FORMAT = "mdssb.sample.v1"
COLUMNS = ("seq", "t", "px", "py", "pz", "qw", "qx", "qy", "qz",
           "fx", "fy", "fz", "tx", "ty", "tz")
ROW_WIDTH = len(COLUMNS)
ROW_BYTES = 8 * ROW_WIDTH
# A JSON sample has seq and the arrays of a recording (mdssb.SAMPLE_ARRAYS), which fill
# the columns after seq in order.
#: Largest payload read; a rig sends a few hundred rows at most per message.
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
_MIN_QUATERNION_NORM = 0.5
_MAX_SEQ = 2.0**53  # float64 holds every integer below this, not every one above


#: What a session's keys carry: the rig's samples, the service's labels and feedback.
KEY_KINDS = ("samples", "labels", "feedback")
#: The first chunk of every key of the service's own.
SESSIONS_ROOT = "mdssb"
_PREFIX = f"{SESSIONS_ROOT}/sessions"


def session_key(session_id: str, kind: str) -> str:
    """A session's Zenoh key of one kind (`KEY_KINDS`); ``*`` as the id gives the key
    expression of that kind for every session."""
    if kind not in KEY_KINDS:
        raise ValueError(f"kind: {kind!r} is none of {', '.join(KEY_KINDS)}")
    return f"{_PREFIX}/{session_id}/{kind}"


def session_of(key: str) -> str | None:
    """The session id in a key made by `session_key`, or None for any other key."""
    parts = key.split("/")
    if len(parts) != 4 or "/".join(parts[:2]) != _PREFIX or parts[3] not in KEY_KINDS:
        return None
    return parts[2]


def keys(session_id: str) -> dict[str, str]:
    """A session's keys as the REST API names them (``samples_key``, ...)."""
    return {f"{kind}_key": session_key(session_id, kind) for kind in KEY_KINDS}


#: Every session's samples: what the service subscribes to.
SAMPLES_KEYS = session_key("*", "samples")
#: Every key of every session.
ALL_KEYS = f"{_PREFIX}/**"


@dataclass
class Decoded:
    """What one payload held.

    Attributes
    ----------
    rows : ndarray, shape (n, 15)
        The samples read, in the order they came.
    problems : list of str
        Why each unreadable part was refused (a whole payload, or one JSON item).
    refused : int
        Samples (or, for an unreadable payload, messages) refused.
    """

    rows: np.ndarray
    problems: list[str] = field(default_factory=list)
    refused: int = 0


def _empty() -> np.ndarray:
    return np.zeros((0, ROW_WIDTH))


def encode_rows(rows) -> bytes:
    """The ``mdssb.sample.v1`` bytes of rows of 15 values.

    Parameters
    ----------
    rows : array_like, shape (n, 15) or (15,)
        ``seq, t, px, py, pz, qw, qx, qy, qz, fx, fy, fz, tx, ty, tz``.
    """
    rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
    if rows.ndim != 2 or rows.shape[1] != ROW_WIDTH:
        raise ValueError(f"rows: expected shape (n, {ROW_WIDTH}), got {rows.shape}")
    return np.ascontiguousarray(rows, dtype="<f8").tobytes()


def decode(payload: bytes) -> Decoded:
    """Read a samples payload, binary or JSON; never raises.

    Parameters
    ----------
    payload : bytes

    Returns
    -------
    Decoded
    """
    if len(payload) == 0:
        return Decoded(_empty(), ["payload: empty message"], 1)
    if len(payload) > MAX_PAYLOAD_BYTES:
        return Decoded(_empty(), [f"payload: {len(payload)} bytes; at most "
                                  f"{MAX_PAYLOAD_BYTES} per message"], 1)
    if payload.lstrip()[:1] in (b"{", b"["):
        return _decode_json(payload)
    if len(payload) % ROW_BYTES:
        return Decoded(_empty(), [
            f"payload: {len(payload)} bytes is not a whole number of {ROW_BYTES}-byte "
            f"{FORMAT} rows ({ROW_WIDTH} float64: {', '.join(COLUMNS)})"], 1)
    rows = np.frombuffer(payload, dtype="<f8").astype(np.float64).reshape(-1, ROW_WIDTH)
    return Decoded(rows)


def _decode_json(payload: bytes) -> Decoded:
    try:
        value = json.loads(payload)
    except (ValueError, RecursionError) as e:  # UnicodeDecodeError is a ValueError
        return Decoded(_empty(), [f"payload: not valid JSON ({e})"], 1)
    items = value if isinstance(value, list) else [value]
    rows, problems = [], []
    for i, item in enumerate(items):
        where = f"samples[{i}]" if isinstance(value, list) else "sample"
        try:
            rows.append(_json_row(item, where))
        except ValueError as e:
            problems.append(str(e))
    out = np.array(rows, dtype=np.float64) if rows else _empty()
    return Decoded(out, problems, len(problems))


def _number(value, where: str) -> float:
    # bool is an int to Python, but true is not a coordinate.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: expected a number, got {type(value).__name__}")
    return float(value)


def _json_row(item, where: str) -> list[float]:
    if not isinstance(item, dict):
        raise ValueError(f"{where}: expected an object, got {type(item).__name__}")
    expected = {"seq", *SAMPLE_ARRAYS}
    unknown, missing = set(item) - expected, expected - set(item)
    if unknown or missing:
        raise ValueError(f"{where}: " + "; ".join(
            part for part in (f"unknown keys {sorted(unknown)}" if unknown else "",
                              f"missing keys {sorted(missing)}" if missing else "") if part))
    row = [_number(item["seq"], f"{where}.seq")]
    for name, width in SAMPLE_ARRAYS.items():
        value = item[name]
        if width == 1:
            row.append(_number(value, f"{where}.{name}"))
            continue
        if not isinstance(value, list) or len(value) != width:
            raise ValueError(f"{where}.{name}: expected {width} numbers")
        row.extend(_number(v, f"{where}.{name}[{k}]") for k, v in enumerate(value))
    return row


def all_usable(rows: np.ndarray) -> bool:
    """Whether every row passes `check_rows`, in one test for the usual good traffic.

    NaN fails every comparison, so a single sum and a few reductions decide it; the
    row-by-row reasons are only worked out when something is wrong.
    """
    if len(rows) == 0:
        return True
    seq = rows[:, 0]
    norms2 = np.einsum("ij,ij->i", rows[:, 5:9], rows[:, 5:9])
    return bool(np.isfinite(rows.sum()) and seq.min() >= 0 and seq.max() < _MAX_SEQ
                and norms2.min() >= _MIN_QUATERNION_NORM**2 and np.isfinite(norms2.max())
                and (np.floor(seq) == seq).all())


def check_rows(rows: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Which decoded rows hold a usable sample, and why the others do not.

    A usable row has a whole, non-negative ``seq``, only finite values and a
    quaternion that can be normalised (norm >= 0.5).

    Returns
    -------
    good : ndarray of bool, shape (n,)
    problems : list of str
        One per refused row, naming its ``seq`` (when readable) and the column.
    """
    if all_usable(rows):
        return np.ones(len(rows), dtype=bool), []
    seq = rows[:, 0]
    norms2 = np.einsum("ij,ij->i", rows[:, 5:9], rows[:, 5:9])
    finite = np.isfinite(rows)
    seq_ok = finite[:, 0] & (seq >= 0) & (seq < _MAX_SEQ) & (np.floor(seq) == seq)
    values_ok = finite[:, 1:].all(axis=1)
    norms = np.sqrt(norms2)
    # NaN is named already; an overflowing norm (1e200) is no rotation either.
    quaternion_ok = ~values_ok | ((norms >= _MIN_QUATERNION_NORM) & np.isfinite(norms))
    good = seq_ok & values_ok & quaternion_ok
    problems = []
    for i in np.flatnonzero(~good):
        if not seq_ok[i]:
            problems.append(f"seq: {float(seq[i])!r} is not a whole number >= 0")
        elif not values_ok[i]:
            column = COLUMNS[1 + int(np.argmin(finite[i, 1:]))]
            problems.append(f"seq {int(seq[i])}: {column} is not finite")
        else:
            problems.append(f"seq {int(seq[i])}: quaternion has norm {norms[i]:.3g}; a "
                            "rotation needs a unit quaternion (w, x, y, z)")
    return good, problems
