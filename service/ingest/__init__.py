"""Turning an uploaded extraction into validated float64 arrays, and storing them losslessly.

The body of ``POST /v1/extractions`` arrives in one of three forms (SPEC section 6):

* JSON (:func:`parse_json`): metadata and ``samples`` in one object;
* CSV (:func:`parse_csv`): one row per sample, metadata from the query parameters;
* npz (:func:`parse_npz`): a numpy archive of the five arrays, metadata from the query
  parameters and optionally from a ``metadata`` entry in the archive.

Each parser returns an :class:`Upload` or raises :class:`UploadError`, whose ``field``
names what to fix; the router turns it into a problem+json 422 with
``errors: [{"field": ..., "detail": ...}]``. Nothing here imports the web framework.

Field names
-----------
``"body"`` (not parseable at all, or a CSV line of the wrong width), ``"header"`` (CSV
header row), a metadata key (``"tooth"``, ``"operator"``, ``"tooth_frame.position"``,
...), an unknown key as sent (``"colour"``, ``"samples.rx"``), ``"metadata"`` (the npz's
embedded metadata entry), or ``"samples.<array>"`` for the five arrays. Array fields
carry no row index: the index is in the detail (``"sample 3: ..."``, and for CSV also
the line), so a client can match the field against a fixed list, and errors raised
by :func:`mdssb._preprocess.validate_recording` read the same as ours.

Decisions
---------
* Metadata: ``tooth``, ``operator``, ``operator_level`` and ``successful`` are
  required; ``specimen`` and ``notes`` default to ``""`` and ``tooth_frame`` to
  ``None`` (JSON ``null`` counts as absent for these three). ``operator`` and
  ``specimen`` are ids, so surrounding whitespace is stripped; ``notes`` is kept as
  sent. Unknown keys are rejected rather than dropped, so a misspelt ``successfull``
  cannot silently lose the flag; the router must therefore pass only the metadata
  query parameters.
* ``successful`` must be a JSON boolean. Only query parameters (the ``metadata``
  argument of :func:`parse_csv` and :func:`parse_npz`) may spell it ``"true"`` or
  ``"false"``, because a query string has no booleans; there ``tooth_frame`` may be
  a JSON string. Metadata embedded in an npz is JSON and as strict as a JSON body.
* Numbers: JSON integers and floats only. Booleans, strings (even ``"1.0"``),
  ``null`` and the tokens ``NaN``/``Infinity``, which Python's json reads but which
  are not JSON, are rejected naming the array and the sample. Duplicate object keys
  are rejected too: which of the two values would be meant is a guess.
* JSON has a fast path. With Python's ``json`` alone, JSON uploads were slow twice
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
* Quaternions: a row whose norm is within ``1e-12`` of one is kept bit for bit;
  other rows are divided by their norm. Dividing an already unit row by its computed
  norm changes its last bit about half the time, which would make storage lossy for
  no gain; every row is unit to well below what any later computation resolves.
  ``tooth_frame.quaternion`` follows the same rule.
* CSV: comma-separated, UTF-8 (a BOM is allowed), ``\\n`` or ``\\r\\n`` line ends,
  header row required, column names case-insensitive and in any order. Unknown or
  repeated columns are an error naming them (field ``"header"``): a column the
  service would drop is data the uploader believed stored. Blank lines are skipped;
  cells must be plain decimal numbers (``nan``/``inf`` parse but are then rejected
  as not finite). Errors name the file's line (the header is line 1) and the sample.
* npz: read with ``allow_pickle=False``; each member's ``.npy`` header is checked
  (names, dtype, shape, size) before anything is decompressed, so a small archive
  cannot expand into gigabytes. Arrays must be real numeric (float, int, uint);
  unknown members are an error. The ``metadata`` member is a JSON object in a string
  array (0-d or one element); keys given in the ``metadata`` argument win over it.
* Size: at most :data:`MAX_SAMPLES` samples per upload (field ``"samples.t"``),
  read at call time so the service settings can change it. Body size is the
  router's limit.
"""

from __future__ import annotations

import io
import json
import math
import re
import warnings
import zipfile
from dataclasses import dataclass
from itertools import chain
from typing import Any

import msgspec
import numpy as np

from mdssb._preprocess import validate_recording
from mdssb.teeth import tooth as _tooth

__all__ = [
    "ARRAY_WIDTHS",
    "CSV_COLUMNS",
    "LEVELS",
    "MAX_SAMPLES",
    "METADATA_KEYS",
    "Upload",
    "UploadError",
    "decode_array",
    "encode_array",
    "metadata_fields",
    "parse_csv",
    "parse_json",
    "parse_npz",
]

#: Upper bound on samples per upload: 2,000,000 is over five hours at 100 Hz, while a
#: study recording is about a minute. Read at call time, so it can be reconfigured.
MAX_SAMPLES = 2_000_000

#: Sample arrays and their row widths (1 means a 1-D array).
ARRAY_WIDTHS = {"t": 1, "position": 3, "quaternion": 4, "force": 3, "torque": 3}

#: CSV columns and the array each one fills, in storage order.
CSV_COLUMNS = {
    "t": ("t", 0),
    "px": ("position", 0), "py": ("position", 1), "pz": ("position", 2),
    "qw": ("quaternion", 0), "qx": ("quaternion", 1), "qy": ("quaternion", 2),
    "qz": ("quaternion", 3),
    "fx": ("force", 0), "fy": ("force", 1), "fz": ("force", 2),
    "tx": ("torque", 0), "ty": ("torque", 1), "tz": ("torque", 2),
}

LEVELS = ("expert", "student")
METADATA_KEYS = (
    "tooth", "operator", "operator_level", "successful", "specimen", "notes", "tooth_frame",
)
_REQUIRED_METADATA = ("tooth", "operator", "operator_level", "successful")
_MAX_ID_CHARS = 200
_MAX_NOTES_CHARS = 10_000
_COMPONENTS = {1: "", 3: " (x, y, z)", 4: " (w, x, y, z)"}

# Same threshold as mdssb's validate_recording: below half a unit a quaternion is more
# likely a garbled reading than a rotation that lost precision.
_MIN_QUATERNION_NORM = 0.5
# Far above the few ulp a computed unit quaternion is off by, far below any precision a
# rig or the analysis resolves (see "Quaternions" in the module notes).
_UNIT_TOLERANCE = 1e-12
# The embedded metadata holds at most a few short strings and 10,000 characters of notes.
_MAX_METADATA_BYTES = 1 << 20

# What numpy's CSV reader accepts as a number; used only to find the offending cell
# after it failed, so that the error can name it.
_CSV_NUMBER = re.compile(
    r"\s*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)\s*", re.IGNORECASE
)
# How JSON escapes a colon (see _keys_unique). Searched for only in a body that has a
# backslash at all: finding none is a memchr, far cheaper than this search.
_ESCAPED_COLON = re.compile(rb"\\u003[aA]")


class UploadError(ValueError):
    """An upload that cannot be stored, naming the offending field.

    Parameters
    ----------
    field : str
        What to fix, e.g. ``"samples.position"``, ``"tooth"`` or ``"body"``.
    detail : str
        Why, in words, naming the sample or line when known.
    """

    def __init__(self, field: str, detail: str):
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail

    def __reduce__(self):
        # The default pickling re-calls __init__ with the one formatted message; jobs
        # cross process boundaries, so keep the two parts.
        return type(self), (self.field, self.detail)

    def to_dict(self) -> dict:
        """The error as one item of a problem+json ``errors`` list."""
        return {"field": self.field, "detail": self.detail}


@dataclass(frozen=True, eq=False)
class Upload:
    """A validated extraction, ready to store.

    Attributes
    ----------
    tooth : int
        FDI code.
    operator, operator_level, specimen, notes : str
        Metadata; ``operator_level`` is ``"expert"`` or ``"student"``.
    successful : bool
        Whether the tooth came out.
    tooth_frame : dict or None
        ``{"position": [3 floats], "quaternion": [4 floats, w x y z]}``.
    t : ndarray, shape (T,)
        Seconds, strictly increasing.
    position, force, torque : ndarray, shape (T, 3)
        Metres, newtons and newton metres.
    quaternion : ndarray, shape (T, 4)
        Unit ``w, x, y, z``.

    Notes
    -----
    Arrays are C-contiguous native float64. The object has the attributes
    :func:`mdssb.preprocess` reads, so ``preprocess(upload)`` works as it is.
    """

    tooth: int
    operator: str
    operator_level: str
    successful: bool
    specimen: str
    notes: str
    tooth_frame: dict | None
    t: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    force: np.ndarray
    torque: np.ndarray

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return len(self.t)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, in seconds."""
        return float(self.t[-1] - self.t[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The sample arrays by name, in the order of :data:`ARRAY_WIDTHS`."""
        return {name: getattr(self, name) for name in ARRAY_WIDTHS}

    def metadata(self) -> dict:
        """The non-array fields, with the tooth's group and jaw, ``n_samples`` and
        ``duration_s``."""
        info = _tooth(self.tooth)
        frame = self.tooth_frame
        return {
            "tooth": self.tooth,
            "group": info.group,
            "jaw": info.jaw,
            "operator": self.operator,
            "operator_level": self.operator_level,
            "successful": self.successful,
            "specimen": self.specimen,
            "notes": self.notes,
            "tooth_frame": None if frame is None else {k: list(v) for k, v in frame.items()},
            "n_samples": self.n_samples,
            "duration_s": self.duration_s,
        }


# --------------------------------------------------------------------------- parsing


class _NotJson:
    """Stands in for a ``NaN``/``Infinity`` token so the error can name where it was."""

    __slots__ = ("token",)

    def __init__(self, token: str):
        self.token = token

    def __repr__(self) -> str:
        return self.token


class _DuplicateKeys(dict):
    """A JSON object that repeated a key; rejected where its path is known."""

    duplicate: str = ""


# The JSON body's shape for msgspec's parser (see "JSON has a fast path" in the module
# notes). Sample rows are tuples of floats; the metadata is Any, as Python's json
# reads it, for metadata_fields to judge as on the detailed path.
_FAST_SAMPLES = msgspec.defstruct(
    "_FastSamples",
    [(name, list[float] if width == 1 else list[tuple[(float,) * width]])
     for name, width in ARRAY_WIDTHS.items()],
    forbid_unknown_fields=True,
)
_FAST_BODY = msgspec.json.Decoder(msgspec.defstruct(
    "_FastBody",
    [*((key, Any) for key in _REQUIRED_METADATA), ("samples", _FAST_SAMPLES),
     *((key, Any, msgspec.UNSET) for key in METADATA_KEYS if key not in _REQUIRED_METADATA)],
    forbid_unknown_fields=True,
))


def _pairs(pairs: list) -> dict:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen = set()
        first = next(k for k, _ in pairs if k in seen or seen.add(k))
        obj = _DuplicateKeys(obj)
        obj.duplicate = first
    return obj


def _loads(text, field: str):
    try:
        return json.loads(text, parse_constant=_NotJson, object_pairs_hook=_pairs)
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


def _describe(value) -> str:
    """A JSON value in words, for saying why it is not a number."""
    if isinstance(value, _NotJson):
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


def _object(value, path: str, allowed, required=()) -> dict:
    """Check a JSON object's keys: no duplicates, no unknown keys, required ones there."""
    if not isinstance(value, dict):
        raise UploadError(path or "body", f"expected a JSON object, got {_kind(value)}")
    if isinstance(value, _DuplicateKeys):
        raise UploadError(_path(path, value.duplicate), "key given more than once")
    unknown = [k for k in value if k not in allowed]
    if unknown:
        names = ", ".join(repr(k) for k in unknown)
        raise UploadError(
            _path(path, unknown[0]),
            f"unknown field{'s' if len(unknown) > 1 else ''} {names}; expected "
            + ", ".join(allowed),
        )
    for key in required:
        if key not in value:
            raise UploadError(_path(path, key), "required")
    return value


def _kind(value) -> str:
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, _NotJson):
        return value.token
    if isinstance(value, int | float):
        return f"the number {value!r}"
    return type(value).__name__


_NUMBER_TYPES = {float, int}


def _numbers(field: str, value, width: int, item: str = "sample") -> np.ndarray:
    """A JSON list of numbers (``width`` 1) or of rows of ``width`` numbers as float64.

    Fast path: numpy infers the dtype of the whole list at C speed, which already
    rejects strings, ``null``, ``NaN`` stand-ins and ragged rows (they give another
    dtype, shape or an error). Inference does turn a boolean mixed with numbers into
    1 or 0, so the rows holding an exact 0 or 1 are looked at in Python; real data
    has few. Anything the fast path doubts goes to :func:`_checked_numbers`, which
    walks the list and names the first offending sample.
    """
    if not isinstance(value, list):
        raise UploadError(field, f"expected a list, got {_kind(value)}")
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
    """:func:`_numbers` the slow way: type checks that name the first bad sample."""

    if width == 1:
        if not set(map(type, value)) <= _NUMBER_TYPES:
            i, v = next((i, v) for i, v in enumerate(value) if type(v) not in _NUMBER_TYPES)
            raise UploadError(field, f"{item} {i}: {_describe(v)}")
    else:
        if not value:
            return np.empty((0, width))
        if set(map(type, value)) != {list}:
            i, v = next((i, v) for i, v in enumerate(value) if type(v) is not list)
            raise UploadError(
                field, f"sample {i}: expected a list of {width} numbers{_COMPONENTS[width]}, "
                f"got {_kind(v)}"
            )
        if set(map(len, value)) != {width}:
            i, v = next((i, v) for i, v in enumerate(value) if len(v) != width)
            raise UploadError(
                field, f"sample {i} has {len(v)} values; expected {width}{_COMPONENTS[width]}"
            )
        if not set(map(type, chain.from_iterable(value))) <= _NUMBER_TYPES:
            i, j, v = next(
                (i, j, v) for i, row in enumerate(value) for j, v in enumerate(row)
                if type(v) not in _NUMBER_TYPES
            )
            raise UploadError(field, f"sample {i}, value {j}: {_describe(v)}")
    try:
        return np.array(value, dtype=np.float64)
    except OverflowError:  # an integer beyond float64's range
        for i, row in enumerate(value):
            for j, v in enumerate([row] if width == 1 else row):
                if isinstance(v, int) and abs(v) > 1e308:
                    where = f"{item} {i}" if width == 1 else f"{item} {i}, value {j}"
                    raise UploadError(field, f"{where}: {_describe(v)}") from None
        raise


def _unit_rows(q: np.ndarray) -> np.ndarray:
    """Normalise the rows of ``q`` that are not already unit (see the module notes)."""
    norms = np.sqrt(np.einsum("ij,ij->i", q, q))
    off = np.abs(norms - 1.0) > _UNIT_TOLERANCE
    if off.any():
        q = q.copy()
        q[off] /= norms[off, None]
    return q


def _tooth_frame(value) -> dict | None:
    if value is None:
        return None
    frame = _object(value, "tooth_frame", ("position", "quaternion"), ("position", "quaternion"))
    out = {}
    for key, n in (("position", 3), ("quaternion", 4)):
        field = f"tooth_frame.{key}"
        arr = _numbers(field, frame[key], 1, item="value")
        if arr.shape != (n,):
            raise UploadError(field, f"expected {n} numbers{_COMPONENTS[n]}, got {len(arr)}")
        if not np.isfinite(arr).all():
            raise UploadError(field, f"value {int(np.argmax(~np.isfinite(arr)))} is not finite")
        out[key] = arr
    if np.linalg.norm(out["quaternion"]) < _MIN_QUATERNION_NORM:
        raise UploadError(
            "tooth_frame.quaternion", "norm below 0.5; a rotation needs a unit quaternion"
        )
    out["quaternion"] = _unit_rows(out["quaternion"][None])[0]
    return {key: arr.tolist() for key, arr in out.items()}


def _string(raw: dict, key: str, limit: int, *, strip: bool, required: bool) -> str:
    value = raw.get(key)
    if value is None and not required:
        return ""
    if not isinstance(value, str):
        raise UploadError(key, f"expected a string, got {_kind(value)}")
    if strip:
        value = value.strip()
    if required and not value:
        raise UploadError(key, "must not be empty")
    if len(value) > limit:
        raise UploadError(key, f"at most {limit} characters, got {len(value)}")
    return value


def _from_query(raw: dict) -> dict:
    """Query-parameter spellings of metadata: ``"true"``/``"false"`` and a JSON
    ``tooth_frame``."""
    raw = dict(raw)
    if isinstance(raw.get("successful"), str) and raw["successful"] in ("true", "false"):
        raw["successful"] = raw["successful"] == "true"
    if isinstance(raw.get("tooth_frame"), str):
        raw["tooth_frame"] = _loads(raw["tooth_frame"], "tooth_frame")
    return raw


def metadata_fields(raw: dict, *, from_query: bool = False) -> dict:
    """Validate an extraction's metadata.

    Parameters
    ----------
    raw : dict
        Keys from :data:`METADATA_KEYS`; ``tooth``, ``operator``, ``operator_level``
        and ``successful`` are required.
    from_query : bool, default False
        The values come from query parameters: ``successful`` may then be the string
        ``"true"`` or ``"false"`` and ``tooth_frame`` a JSON string. Everywhere else
        ``successful`` must be a real boolean.

    Returns
    -------
    dict
        ``tooth`` (int FDI code), ``operator``, ``operator_level``, ``successful``,
        ``specimen``, ``notes``, ``tooth_frame`` (validated dict or None).

    Raises
    ------
    UploadError
        Naming the first offending key: an unknown or missing key, an invalid tooth
        (the message of :func:`mdssb.teeth.tooth`), a wrong type, an empty or too long
        string, a level other than expert/student, a malformed tooth frame.
    """
    if from_query and isinstance(raw, dict):
        raw = _from_query(raw)
    raw = _object(raw, "", METADATA_KEYS, _REQUIRED_METADATA)
    try:
        fdi = _tooth(raw["tooth"]).fdi
    except ValueError as e:
        detail = str(e)
        raise UploadError("tooth", detail.removeprefix("tooth: ")) from None
    level = raw["operator_level"]
    if level not in LEVELS:
        got = repr(level) if isinstance(level, str) else _kind(level)
        raise UploadError("operator_level", f"must be 'expert' or 'student', got {got}")
    successful = raw["successful"]
    if not isinstance(successful, bool):
        got = repr(successful) if isinstance(successful, str) else _kind(successful)
        allowed = "true or false" + (' (or the strings "true", "false")' if from_query else "")
        raise UploadError("successful", f"must be {allowed}, got {got}")
    return {
        "tooth": fdi,
        "operator": _string(raw, "operator", _MAX_ID_CHARS, strip=True, required=True),
        "operator_level": level,
        "successful": successful,
        "specimen": _string(raw, "specimen", _MAX_ID_CHARS, strip=True, required=False),
        "notes": _string(raw, "notes", _MAX_NOTES_CHARS, strip=False, required=False),
        "tooth_frame": _tooth_frame(raw.get("tooth_frame")),
    }


def _too_many(n: int) -> UploadError:
    return UploadError("samples.t", f"{n} samples; at most {MAX_SAMPLES} per upload")


def _upload(meta: dict, arrays: dict[str, np.ndarray]) -> Upload:
    """Run mdssb's recording checks on the arrays and build the Upload."""
    if len(arrays["t"]) > MAX_SAMPLES:
        raise _too_many(len(arrays["t"]))
    try:
        rec = validate_recording(
            arrays["t"], arrays["position"], arrays["quaternion"], arrays["force"],
            arrays["torque"],
        )
    except ValueError as e:
        name, sep, rest = str(e).partition(": ")
        if sep and name in ARRAY_WIDTHS:
            raise UploadError(f"samples.{name}", rest) from None
        raise UploadError("samples", str(e)) from None
    # validate_recording divided every row by its norm; keep the rows that were unit.
    quaternion = _unit_rows(np.asarray(arrays["quaternion"], dtype=np.float64))
    return Upload(
        **meta, t=rec.t, position=rec.position, quaternion=quaternion, force=rec.force,
        torque=rec.torque,
    )


def parse_json(body: bytes) -> Upload:
    """Parse a JSON upload (the SPEC section 6 shape).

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
        ``"body"`` when the body is not a JSON object; otherwise naming the key or the
        array (see the module notes).
    """
    if not isinstance(body, str | bytes | bytearray):
        body = bytes(body)  # e.g. a memoryview, which json does not read
    upload = _fast_json(body)
    if upload is not None:
        return upload
    obj = _object(_loads(body, "body"), "", (*METADATA_KEYS, "samples"),
                  (*_REQUIRED_METADATA, "samples"))
    meta = metadata_fields({k: v for k, v in obj.items() if k != "samples"})
    samples = _object(obj["samples"], "samples", tuple(ARRAY_WIDTHS), tuple(ARRAY_WIDTHS))
    t = samples["t"]
    # Before any conversion, so an oversized upload costs no more memory than its text.
    if isinstance(t, list) and len(t) > MAX_SAMPLES:
        raise _too_many(len(t))
    n = len(t) if isinstance(t, list) else None
    arrays = {}
    for name, width in ARRAY_WIDTHS.items():
        value = samples[name]
        if name != "t" and n and isinstance(value, list) and len(value) != n:
            raise UploadError(f"samples.{name}", f"has {len(value)} rows but t has {n} samples")
        arrays[name] = _numbers(f"samples.{name}", value, width)
    return _upload(meta, arrays)


def _fast_json(body: str | bytes | bytearray) -> Upload | None:
    """The upload as msgspec reads the body, or None when the detailed path must decide.

    None for a body msgspec refuses (not JSON, or not of the upload's shape: a key
    unknown or missing, a row of another width, anything but a number in the
    samples, a number beyond float64, also ``NaN``, a lone surrogate, a byte order
    mark, UTF-16...), one that may repeat a key, and one that fails validation; the
    detailed path then gives the error, as it did before there was a fast path.
    """
    try:
        decoded = _FAST_BODY.decode(body)
    except (ValueError, RecursionError):  # msgspec.DecodeError is a ValueError
        return None
    obj = _present_fields(decoded)
    samples = obj["samples"] = _present_fields(decoded.samples)
    if not _keys_unique(body, obj) or len(samples["t"]) > MAX_SAMPLES:
        return None
    arrays = {name: _float_array(samples[name], width) for name, width in ARRAY_WIDTHS.items()}
    try:
        return _upload(metadata_fields({k: v for k, v in obj.items() if k != "samples"}),
                       arrays)
    except UploadError:
        return None


def _present_fields(struct: msgspec.Struct) -> dict:
    """A decoded struct's fields, without the optional ones the body left out."""
    values = {name: getattr(struct, name) for name in struct.__struct_fields__}
    return {name: value for name, value in values.items() if value is not msgspec.UNSET}


def _float_array(rows: list, width: int) -> np.ndarray:
    """Rows of floats as a float64 array; msgspec has checked every value already, so
    this is a copy at C speed, unlike :func:`_numbers`, which must look at each one."""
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


# ------------------------------------------------------------------------------- CSV


def _csv_cell_error(lines: list[str], names: list[str], reader_error: ValueError):
    """Find and name the line and cell numpy's CSV reader stopped at."""
    sample = 0
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(names):
            raise UploadError(
                "body", f"line {number} (sample {sample}) has {len(cells)} cells; the header "
                f"has {len(names)}"
            )
        for cell, name in zip(cells, names, strict=True):
            if not _CSV_NUMBER.fullmatch(cell):
                shown = cell.strip()
                shown = shown if len(shown) <= 40 else shown[:37] + "..."
                raise UploadError(
                    f"samples.{CSV_COLUMNS[name][0]}",
                    f"line {number} (sample {sample}), column {name!r}: {shown!r} is not a "
                    "number",
                )
        sample += 1
    raise UploadError("body", f"could not read the CSV: {reader_error}")


def parse_csv(body: bytes, metadata: dict) -> Upload:
    """Parse a CSV upload: one header row, then one row per sample.

    Parameters
    ----------
    body : bytes or str
        Columns ``t, px, py, pz, qw, qx, qy, qz, fx, fy, fz, tx, ty, tz`` in any order
        (names case-insensitive). Write floats with ``repr`` to keep them bit for bit.
    metadata : dict
        The metadata, usually the query parameters (see :func:`metadata_fields`,
        ``from_query=True``).

    Returns
    -------
    Upload

    Raises
    ------
    UploadError
        ``"header"`` for an unknown, repeated or absent header row; ``"samples.<array>"``
        for a missing column, a bad cell (naming line, sample and column) or a failed
        recording check; ``"body"`` for undecodable text or a line of the wrong width.
    """
    meta = metadata_fields(metadata, from_query=True)
    if isinstance(body, str):
        text = body.removeprefix("\ufeff")
    else:
        try:
            text = bytes(body).decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise UploadError("body", f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    header, _, rest = text.partition("\n")
    names = [cell.strip().strip('"').strip().lower() for cell in header.split(",")]
    expected = ",".join(CSV_COLUMNS)
    if not header.strip():
        raise UploadError("header", f"the first line must name the columns: {expected}")
    if all(_CSV_NUMBER.fullmatch(name) for name in names):
        raise UploadError(
            "header", f"the first line must name the columns ({expected}), got numbers: "
            f"{header.strip()[:60]!r}"
        )
    unknown = [name for name in names if name not in CSV_COLUMNS]
    if unknown:
        s = "s" if len(unknown) > 1 else ""
        raise UploadError(
            "header", f"unknown column{s} {', '.join(map(repr, unknown))}; expected {expected}"
        )
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise UploadError("header", "repeated column " + ", ".join(map(repr, repeated)))
    for name, (array, _) in CSV_COLUMNS.items():
        if name not in names:
            raise UploadError(f"samples.{array}", f"CSV column {name!r} is missing")

    if rest.strip():
        try:
            with warnings.catch_warnings():
                # Blank lines are skipped, and not counting them towards max_rows is
                # what is wanted; numpy warns about that change of behaviour.
                warnings.filterwarnings("ignore", "Input line", UserWarning)
                # One row past the limit is enough to know the upload is too large.
                data = np.loadtxt(io.StringIO(rest, newline=None), delimiter=",",
                                  dtype=np.float64, comments=None, ndmin=2,
                                  max_rows=MAX_SAMPLES + 1)
        except ValueError as e:
            _csv_cell_error(text.splitlines(), names, e)
    else:
        data = np.empty((0, len(names)))
    if len(data) > MAX_SAMPLES:
        raise UploadError("samples.t", f"more than {MAX_SAMPLES} samples per upload")
    column = {name: i for i, name in enumerate(names)}
    arrays = {}
    for array, width in ARRAY_WIDTHS.items():
        cols = [column[name] for name, (a, _) in CSV_COLUMNS.items() if a == array]
        arrays[array] = np.ascontiguousarray(data[:, cols[0]] if width == 1 else data[:, cols])
    return _upload(meta, arrays)


# ------------------------------------------------------------------------------- npz


# What a damaged or exotic zip member raises on reading (encrypted: RuntimeError, unknown
# compression: NotImplementedError).
_ZIP_ERRORS = (ValueError, OSError, EOFError, RuntimeError, NotImplementedError,
               zipfile.BadZipFile)


def _npz_headers(archive: zipfile.ZipFile) -> dict[str, tuple[tuple, np.dtype]]:
    """Shape and dtype of every member, read from the ``.npy`` headers alone."""
    members = {}
    for info in archive.infolist():
        name = info.filename.removesuffix(".npy")
        if name not in ARRAY_WIDTHS and name != "metadata":
            raise UploadError(
                f"samples.{name}", "unknown array; expected " + ", ".join(ARRAY_WIDTHS)
                + " and optionally metadata"
            )
        field = "metadata" if name == "metadata" else f"samples.{name}"
        if name in members:
            raise UploadError(field, "stored more than once in the archive")
        try:
            with archive.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:
                    raise ValueError(f".npy format version {version} is not supported")
        except _ZIP_ERRORS as e:
            raise UploadError(field, f"not a readable .npy array ({e})") from None
        members[name] = (shape, dtype)
    return members


def _npz_metadata(archive, shape, dtype) -> dict:
    if dtype.kind not in "US" or math.prod(shape) != 1 or len(shape) > 1:
        raise UploadError("metadata", "expected a JSON object in a string array of one element")
    if dtype.itemsize > _MAX_METADATA_BYTES:
        raise UploadError("metadata", f"larger than {_MAX_METADATA_BYTES} bytes")
    try:
        text = archive["metadata"].reshape(()).item()
    except _ZIP_ERRORS as e:
        raise UploadError("metadata", f"not a readable array ({e})") from None
    value = _loads(text, "metadata")  # json decodes bytes as UTF-8 itself
    if not isinstance(value, dict):
        raise UploadError("metadata", f"expected a JSON object, got {_kind(value)}")
    return value


def parse_npz(body: bytes, metadata: dict) -> Upload:
    """Parse a numpy ``.npz`` upload.

    Parameters
    ----------
    body : bytes
        An archive (``np.savez`` or ``np.savez_compressed``) of the arrays ``t`` (T,),
        ``position`` (T, 3), ``quaternion`` (T, 4), ``force`` (T, 3), ``torque``
        (T, 3), of any real numeric dtype, and optionally ``metadata``: a string array
        holding a JSON object of metadata.
    metadata : dict
        Metadata from the query parameters; its keys win over the embedded ones.

    Returns
    -------
    Upload

    Raises
    ------
    UploadError
        ``"body"`` when it is not a zip archive; ``"samples.<array>"`` for a missing,
        unknown, object (pickled), non-numeric, oversized or misshapen array;
        ``"metadata"`` for a bad embedded metadata entry; metadata keys as in
        :func:`metadata_fields`.
    """
    try:
        archive = zipfile.ZipFile(io.BytesIO(body))
    except (*_ZIP_ERRORS, TypeError):
        raise UploadError("body", "not an .npz archive (a zip of .npy arrays)") from None
    with archive:
        members = _npz_headers(archive)
        for name, width in ARRAY_WIDTHS.items():
            if name not in members:
                raise UploadError(f"samples.{name}", "array missing from the archive")
            shape, dtype = members[name]
            field = f"samples.{name}"
            if dtype.hasobject:
                raise UploadError(field, "object arrays are refused (they would need pickle)")
            if dtype.kind not in "fiu" or dtype.itemsize > 8:
                raise UploadError(field, f"dtype {dtype} is not a real number type")
            want = "(T,)" if width == 1 else f"(T, {width})"
            if len(shape) != (1 if width == 1 else 2) or (width > 1 and shape[1] != width):
                raise UploadError(field, f"expected shape {want}, got {shape}")
            if shape[0] > MAX_SAMPLES:
                raise _too_many(shape[0])
        n = members["t"][0][0]
        for name in ARRAY_WIDTHS:
            if members[name][0][0] != n:
                raise UploadError(
                    f"samples.{name}", f"has {members[name][0][0]} rows but t has {n} samples"
                )
        try:
            npz = np.load(io.BytesIO(body), allow_pickle=False)
        except _ZIP_ERRORS as e:
            raise UploadError("body", f"not a readable .npz archive ({e})") from None
        with npz:
            embedded = {}
            if "metadata" in members:
                embedded = _npz_metadata(npz, *members["metadata"])
            arrays = {}
            for name in ARRAY_WIDTHS:
                try:
                    arrays[name] = np.ascontiguousarray(npz[name], dtype=np.float64)
                except _ZIP_ERRORS as e:
                    raise UploadError(f"samples.{name}", f"not a readable array ({e})") from None
    if embedded:
        merged = {**embedded, **_from_query(metadata)}
        meta = metadata_fields(merged)
    else:
        meta = metadata_fields(metadata, from_query=True)
    return _upload(meta, arrays)


# --------------------------------------------------------------------------- storage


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


def upload_from_arrays(meta: dict, arrays: dict[str, np.ndarray]) -> Upload:
    """An `Upload` from metadata (see :func:`metadata_fields`) and sample arrays.

    Runs the same checks as every other upload, e.g. for a live session kept as an
    extraction.

    Raises
    ------
    UploadError
        Naming the array and sample at fault.
    """
    return _upload(meta, arrays)
