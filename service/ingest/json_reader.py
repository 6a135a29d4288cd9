"""JSON uploads: metadata and ``samples`` in one object (the body in docs/api.md).

* Numbers: JSON integers and floats only. Booleans, strings (even ``"1.0"``),
  ``null`` and the tokens ``NaN``/``Infinity``, which Python's json reads but which
  are not JSON, are rejected naming the array and the sample. Duplicate object keys
  are rejected too: which of the two values would be meant is a guess.
* JSON has a fast path. With Python's ``json`` alone, JSON uploads are slow twice
  over: it reads about 2 M numbers/s, and the 24,000 lists holding a paper-scale
  body's rows, alive while it is read, reach the garbage collector's oldest
  generation and so set off full collections over the whole service's heap
  (100-250 ms, every few uploads). msgspec reads the body against the upload's
  shape (``_FAST_BODY``): each row a tuple of floats, which the collector stops
  tracking at its first pass, and only JSON numbers accepted there, converted as
  ``float()`` converts them. It keeps the last of repeated keys and says nothing
  about where a ``NaN`` token was, so its result is kept only when the upload is
  valid and no key repeats; any other body is parsed again with Python's ``json``,
  and that detailed path alone raises. The stored arrays are the same bits either
  way, and every error is the detailed path's.
"""

from __future__ import annotations

import re
from itertools import chain
from typing import Any

import msgspec
import numpy as np

from mdssb import SAMPLE_ARRAYS
from service.ingest import rules
from service.ingest._values import checked_object, json_object, loads, numbers
from service.ingest.errors import Problems, UploadError
from service.ingest.rules import (
    METADATA_KEYS,
    REQUIRED_METADATA,
    Upload,
    finish_upload,
    metadata_fields,
    too_many,
    upload_from_arrays,
)

# How JSON escapes a colon (see _keys_unique). Searched for only in a body that has a
# backslash at all: finding none is a memchr, far cheaper than this search.
_ESCAPED_COLON = re.compile(rb"\\u003[aA]")


# The JSON body's shape for msgspec's parser (see "JSON has a fast path" in the module
# notes). Sample rows are tuples of floats; the metadata is Any, as Python's json
# reads it, for metadata_fields to judge as on the detailed path.
_FAST_SAMPLES = msgspec.defstruct(
    "_FastSamples",
    [(name, list[float] if width == 1 else list[tuple[(float,) * width]])
     for name, width in SAMPLE_ARRAYS.items()],
    forbid_unknown_fields=True,
)
_FAST_BODY = msgspec.json.Decoder(msgspec.defstruct(
    "_FastBody",
    [*((key, Any) for key in REQUIRED_METADATA), ("samples", _FAST_SAMPLES),
     *((key, Any, msgspec.UNSET) for key in METADATA_KEYS if key not in REQUIRED_METADATA)],
    forbid_unknown_fields=True,
))


def parse_json(body: bytes) -> Upload:
    """Parse a JSON upload (the body in docs/api.md).

    Parameters
    ----------
    body : bytes or str
        ``{"tooth": 21, "operator": ..., "operator_level": ..., "successful": ...,
        "specimen": ..., "notes": ..., "tooth_frame": {...} (optional), "samples":
        {"t": [...], "position": [[x, y, z], ...], "quaternion": [[w, x, y, z], ...],
        "force": [[...], ...], "torque": [[...], ...]}}``.

    Returns
    -------
    Upload

    Raises
    ------
    UploadError
        ``"body"`` when the body is not a JSON object; otherwise naming every key and
        array at fault (see `service.ingest.rules`): the metadata and each array are
        checked whatever the others hold, and the recording checks run once every array
        was read.
    """
    if not isinstance(body, str | bytes | bytearray):
        body = bytes(body)  # e.g. a memoryview, which json does not read
    upload = _fast_json(body)
    if upload is not None:
        return upload
    obj = json_object(loads(body, "body"), "")
    problems = Problems()
    # The metadata keys are metadata_fields' to name; unknown ones are named here.
    problems.check(checked_object, obj, "", (*METADATA_KEYS, "samples"), ("samples",))
    meta = problems.check(metadata_fields, {k: v for k, v in obj.items() if k in METADATA_KEYS})
    arrays = problems.check(_arrays, obj["samples"]) if "samples" in obj else None
    return finish_upload(problems, meta, arrays)


def _arrays(samples) -> dict[str, np.ndarray]:
    """The arrays of the ``samples`` object, or every problem of each one."""
    problems = Problems()
    problems.check(checked_object, json_object(samples, "samples"), "samples",
                   tuple(SAMPLE_ARRAYS), tuple(SAMPLE_ARRAYS))
    t = samples.get("t")
    # Before any conversion, so an oversized upload costs no more memory than its text.
    if isinstance(t, list) and len(t) > rules.MAX_SAMPLES:
        raise too_many(len(t))
    n = len(t) if isinstance(t, list) else None
    arrays = {}
    for name, width in SAMPLE_ARRAYS.items():
        if name not in samples:
            continue
        value = samples[name]
        if name != "t" and n and isinstance(value, list) and len(value) != n:
            problems.add(f"samples.{name}", f"has {len(value)} rows but t has {n} samples")
            continue
        arrays[name] = problems.check(numbers, f"samples.{name}", value, width)
    problems.raise_found()
    return arrays


def _fast_json(body: str | bytes | bytearray) -> Upload | None:
    """The upload as msgspec reads the body, or None when the detailed path must decide.

    None for a body msgspec refuses (not JSON, or not of the upload's shape: a key
    unknown or missing, a row of another width, anything but a number in the
    samples, a number beyond float64, also ``NaN``, a lone surrogate, a byte order
    mark, UTF-16...), one that may repeat a key, and one that fails validation; the
    detailed path then gives the error.
    """
    try:
        decoded = _FAST_BODY.decode(body)
    except (ValueError, RecursionError):  # msgspec.DecodeError is a ValueError
        return None
    obj = _present_fields(decoded)
    samples = obj["samples"] = _present_fields(decoded.samples)
    if not _keys_unique(body, obj) or len(samples["t"]) > rules.MAX_SAMPLES:
        return None
    arrays = {name: _float_array(samples[name], width) for name, width in SAMPLE_ARRAYS.items()}
    try:
        return upload_from_arrays(metadata_fields({k: v for k, v in obj.items() if k != "samples"}),
                       arrays)
    except UploadError:
        return None


def _present_fields(struct: msgspec.Struct) -> dict:
    """A decoded struct's fields, without the optional ones the body left out."""
    values = {name: getattr(struct, name) for name in struct.__struct_fields__}
    return {name: value for name, value in values.items() if value is not msgspec.UNSET}


def _float_array(rows: list, width: int) -> np.ndarray:
    """Rows of floats as a float64 array; msgspec has checked every value already, so
    this is a copy at C speed, unlike :func:`numbers`, which must look at each one."""
    flat = rows if width == 1 else chain.from_iterable(rows)
    arr = np.fromiter(flat, np.float64, count=len(rows) * width)
    return arr if width == 1 else arr.reshape(-1, width)


def _keys_unique(body: str | bytes | bytearray, obj: dict) -> bool:
    """Whether no object the parser kept as a dict in ``obj`` repeated a key in ``body``.

    Outside strings, every colon of JSON text ends a key. So when the colons of the
    text are exactly the members of the parsed objects plus the colons in their strings
    (:func:`_colons`), no member was dropped, which is what a repeated key does. A
    colon left uncounted (in a list, or in a dropped value) only makes the answer a
    cautious no. An escaped colon (``\\u003a``) is one character of a parsed string
    but none of the text, so a body holding one is not counted at all.
    """
    if isinstance(body, str):
        body = body.encode()  # msgspec read it, so it has no lone surrogates
    if b"\\" in body and _ESCAPED_COLON.search(body):
        return False
    return body.count(b":") == _colons(obj)


def _colons(obj: dict) -> int:
    """Colons the JSON text of ``obj`` has if no key repeats and no string escapes one:
    one per member, plus those in keys and string values, down through nested objects.
    Lists are not entered: in a valid upload they hold numbers only."""
    count = 0
    for key, value in obj.items():
        count += 1 + key.count(":")
        if isinstance(value, str):
            count += value.count(":")
        elif isinstance(value, dict):
            count += _colons(value)
    return count
