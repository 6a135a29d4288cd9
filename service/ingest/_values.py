"""JSON values checked and described for an upload's error messages.

Python's ``json`` reads ``NaN`` and ``Infinity`` and keeps the last of repeated keys;
neither is JSON, and either would store something the uploader did not mean, so both
are caught here where the path of the value is known. Every error is an `UploadError`
naming the field.
"""

from __future__ import annotations

import json
from itertools import chain

import numpy as np

from service.ingest.errors import Problems, UploadError

#: How the components of a row are named in messages, by the row's width.
COMPONENTS = {1: "", 3: " (x, y, z)", 4: " (w, x, y, z)"}


class NotJson:
    """Stands in for a ``NaN``/``Infinity`` token so the error can name where it was."""

    __slots__ = ("token",)

    def __init__(self, token: str):
        self.token = token

    def __repr__(self) -> str:
        return self.token


class _DuplicateKeys(dict):
    """A JSON object that repeated a key; rejected where its path is known."""

    duplicate: str = ""


def _pairs(pairs: list) -> dict:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen = set()
        first = next(k for k, _ in pairs if k in seen or seen.add(k))
        obj = _DuplicateKeys(obj)
        obj.duplicate = first
    return obj


def loads(text, field: str):
    try:
        return json.loads(text, parse_constant=NotJson, object_pairs_hook=_pairs)
    except RecursionError:
        raise UploadError(field, "JSON nested too deeply") from None
    except UnicodeDecodeError as e:
        raise UploadError(field, f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise UploadError(
            field, f"not valid JSON: {e.msg} (line {e.lineno}, column {e.colno})"
        ) from None
    except ValueError as e:  # e.g. an integer with more digits than Python converts
        raise UploadError(field, f"not valid JSON: {e}") from None


def describe(value) -> str:
    """A JSON value in words, for saying why it is not a number."""
    if isinstance(value, NotJson):
        return f"{value.token} is not valid JSON (non-finite numbers are not allowed)"
    if isinstance(value, bool):
        return f"{'true' if value else 'false'} is a boolean, not a number"
    if value is None:
        return "null is not a number"
    if isinstance(value, str):
        shown = value if len(value) <= 40 else value[:37] + "..."
        return f"{shown!r} is a string, not a number"
    if isinstance(value, list):
        return "a list is not a number"
    if isinstance(value, dict):
        return "an object is not a number"
    if isinstance(value, int):
        return f"{value} is too large for a float64"
    return f"{value!r} is not a number"


def _path(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def json_object(value, path: str) -> dict:
    """``value`` if it is a JSON object, else an `UploadError` naming ``path``."""
    if not isinstance(value, dict):
        raise UploadError(path or "body", f"expected a JSON object, got {kind_of(value)}")
    return value


def checked_object(value, path: str, allowed, required=()) -> dict:
    """Check a JSON object's keys: no duplicates, no unknown keys, required ones there.

    Not an object at all is an `UploadError` of its own (`json_object`); otherwise every
    key at fault is named in one (a repeated key, each unknown key, each missing one).
    """
    json_object(value, path)
    problems = Problems()
    if isinstance(value, _DuplicateKeys):
        problems.add(_path(path, value.duplicate), "key given more than once")
    for key in value:
        if key not in allowed:
            problems.add(_path(path, key), f"unknown field {key!r}; expected "
                         + ", ".join(allowed))
    for key in required:
        if key not in value:
            problems.add(_path(path, key), "required")
    problems.raise_found()
    return value


def kind_of(value) -> str:
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, NotJson):
        return value.token
    if isinstance(value, int | float):
        return f"the number {value!r}"
    return type(value).__name__


_NUMBER_TYPES = {float, int}


def numbers(field: str, value, width: int, item: str = "sample") -> np.ndarray:
    """A JSON list of numbers (``width`` 1) or of rows of ``width`` numbers as float64.

    Fast path: numpy infers the dtype of the whole list at C speed, which already
    rejects strings, ``null``, ``NaN`` stand-ins and ragged rows (they give another
    dtype, shape or an error). Inference does turn a boolean mixed with numbers into
    1 or 0, so the rows holding an exact 0 or 1 are looked at in Python; real data
    has few. Anything the fast path doubts goes to :func:`_checked_numbers`, which
    walks the list and names the first offending sample.
    """
    if not isinstance(value, list):
        raise UploadError(field, f"expected a list, got {kind_of(value)}")
    shape = (len(value),) if width == 1 else (len(value), width)
    try:
        arr = np.array(value)
    except (ValueError, TypeError, OverflowError):
        return _checked_numbers(field, value, width, item)
    if arr.dtype.kind not in "fiu" or arr.shape != shape:
        return _checked_numbers(field, value, width, item)
    arr = arr.astype(np.float64, copy=False)
    exact = (arr == 0.0) | (arr == 1.0)
    suspects = np.flatnonzero(exact if width == 1 else exact.any(axis=1))
    rows = (value[i] for i in suspects.tolist())
    if any(type(v) is bool for v in (rows if width == 1 else chain.from_iterable(rows))):
        return _checked_numbers(field, value, width, item)
    return arr


def _checked_numbers(field: str, value: list, width: int, item: str) -> np.ndarray:
    """:func:`numbers` the slow way: type checks that name the first bad sample."""

    if width == 1:
        if not set(map(type, value)) <= _NUMBER_TYPES:
            i, v = next((i, v) for i, v in enumerate(value) if type(v) not in _NUMBER_TYPES)
            raise UploadError(field, f"{item} {i}: {describe(v)}")
    else:
        if not value:
            return np.empty((0, width))
        if set(map(type, value)) != {list}:
            i, v = next((i, v) for i, v in enumerate(value) if type(v) is not list)
            raise UploadError(
                field, f"sample {i}: expected a list of {width} numbers{COMPONENTS[width]}, "
                f"got {kind_of(v)}"
            )
        if set(map(len, value)) != {width}:
            i, v = next((i, v) for i, v in enumerate(value) if len(v) != width)
            raise UploadError(
                field, f"sample {i} has {len(v)} values; expected {width}{COMPONENTS[width]}"
            )
        if not set(map(type, chain.from_iterable(value))) <= _NUMBER_TYPES:
            i, j, v = next(
                (i, j, v) for i, row in enumerate(value) for j, v in enumerate(row)
                if type(v) not in _NUMBER_TYPES
            )
            raise UploadError(field, f"sample {i}, value {j}: {describe(v)}")
    try:
        return np.array(value, dtype=np.float64)
    except OverflowError:  # an integer beyond float64's range
        for i, row in enumerate(value):
            for j, v in enumerate([row] if width == 1 else row):
                if isinstance(v, int) and abs(v) > 1e308:
                    where = f"{item} {i}" if width == 1 else f"{item} {i}, value {j}"
                    raise UploadError(field, f"{where}: {describe(v)}") from None
        raise
