"""What an extraction must be to be stored: its metadata, its arrays, the limits.

Every reader (`service.ingest.json_reader`, `csv_reader`, `npz_reader`) ends in
`finish_upload`, the recording checks of `upload_from_arrays`, so one set of rules
holds whatever the form of the upload.

Every problem found is reported at once (`UploadError.errors`): the metadata's, each
key's on its own, and the body's, each array's on its own where one does not depend on
another. The recording checks (`mdssb.validate_recording`) run once every array was
read, and name their first problem; so does a CSV for its rows.

Field names
-----------
``"body"`` (not parseable at all, or a CSV line of the wrong width), ``"header"`` (CSV
header row), a metadata key (``"tooth"``, ``"operator"``, ``"tooth_frame.position"``,
...), an unknown key as sent (``"colour"``, ``"samples.rx"``), ``"metadata"`` (the npz's
embedded metadata entry), or ``"samples.<array>"`` for the five arrays. Array fields
carry no row index: the index is in the detail (``"sample 3: ..."``, and for CSV also
the line), so a client can match the field against a fixed list, and errors raised
by `mdssb.validate_recording` read the same as ours.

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
* Quaternions: a row whose norm is within ``1e-12`` of one is kept bit for bit;
  other rows are divided by their norm. Dividing an already unit row by its computed
  norm changes its last bit about half the time, which would make storage lossy for
  no gain; every row is unit to well below what any later computation resolves.
  ``tooth_frame.quaternion`` follows the same rule.
* Size: at most :data:`MAX_SAMPLES` samples per upload (field ``"samples.t"``),
  read at call time, so it can be changed (tests do). Body size is the
  router's limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mdssb import SAMPLE_ARRAYS, InputError, teeth, validate_recording
from service.ingest._values import (
    COMPONENTS,
    checked_object,
    json_object,
    kind_of,
    loads,
    numbers,
)
from service.ingest.errors import Problems, UploadError

#: Upper bound on samples per upload: 2,000,000 is over five hours at 100 Hz, while a
#: study recording is about a minute. Read at call time, so it can be reconfigured.
MAX_SAMPLES = 2_000_000

LEVELS = ("expert", "student")
METADATA_KEYS = (
    "tooth", "operator", "operator_level", "successful", "specimen", "notes", "tooth_frame",
)
REQUIRED_METADATA = ("tooth", "operator", "operator_level", "successful")
_MAX_ID_CHARS = 200
_MAX_NOTES_CHARS = 10_000

# Same threshold as mdssb's validate_recording: below half a unit a quaternion is more
# likely a garbled reading than a rotation that lost precision.
_MIN_QUATERNION_NORM = 0.5
# Far above the few ulp a computed unit quaternion is off by, far below any precision a
# rig or the analysis resolves (see "Quaternions" above).
_UNIT_TOLERANCE = 1e-12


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
        """The sample arrays by name, in the order of :data:`SAMPLE_ARRAYS`."""
        return {name: getattr(self, name) for name in SAMPLE_ARRAYS}

    def metadata(self) -> dict:
        """The non-array fields, with the tooth's group and jaw, ``n_samples`` and
        ``duration_s``."""
        info = teeth.tooth(self.tooth)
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


def unit_rows(q: np.ndarray) -> np.ndarray:
    """Normalise the rows of ``q`` that are not already unit (see "Quaternions" above)."""
    norms = np.sqrt(np.einsum("ij,ij->i", q, q))
    off = np.abs(norms - 1.0) > _UNIT_TOLERANCE
    if off.any():
        q = q.copy()
        q[off] /= norms[off, None]
    return q


def _tooth_frame(value) -> dict | None:
    if value is None:
        return None
    frame = checked_object(value, "tooth_frame", ("position", "quaternion"),
                           ("position", "quaternion"))
    problems = Problems()
    out = {key: problems.check(_frame_part, key, n, frame[key])
           for key, n in (("position", 3), ("quaternion", 4))}
    problems.raise_found()
    if np.linalg.norm(out["quaternion"]) < _MIN_QUATERNION_NORM:
        raise UploadError(
            "tooth_frame.quaternion", "norm below 0.5; a rotation needs a unit quaternion"
        )
    out["quaternion"] = unit_rows(out["quaternion"][None])[0]
    return {key: arr.tolist() for key, arr in out.items()}


def _frame_part(key: str, n: int, value) -> np.ndarray:
    field = f"tooth_frame.{key}"
    arr = numbers(field, value, 1, item="value")
    if arr.shape != (n,):
        raise UploadError(field, f"expected {n} numbers{COMPONENTS[n]}, got {len(arr)}")
    if not np.isfinite(arr).all():
        raise UploadError(field, f"value {int(np.argmax(~np.isfinite(arr)))} is not finite")
    return arr


def _string(key: str, value, limit: int, *, strip: bool) -> str:
    if not isinstance(value, str):
        raise UploadError(key, f"expected a string, got {kind_of(value)}")
    if strip:
        value = value.strip()
    if key in REQUIRED_METADATA and not value:
        raise UploadError(key, "must not be empty")
    if len(value) > limit:
        raise UploadError(key, f"at most {limit} characters, got {len(value)}")
    return value


def _spelled(key: str, value):
    """A query parameter's value as metadata: ``successful`` may be ``"true"`` or
    ``"false"``, and ``tooth_frame`` is JSON text."""
    if key == "successful" and isinstance(value, str) and value in ("true", "false"):
        return value == "true"
    if key == "tooth_frame" and isinstance(value, str):
        return loads(value, "tooth_frame")
    return value


def query_spellings(raw: dict) -> dict:
    """Query-parameter spellings of metadata: ``"true"``/``"false"`` and a JSON
    ``tooth_frame``."""
    return {key: _spelled(key, value) for key, value in raw.items()}


#: What an optional key is when it is absent (or JSON null).
_DEFAULTS = {"specimen": "", "notes": "", "tooth_frame": None}


def _value(key: str, value, from_query: bool):
    """One metadata value, checked (see `metadata_fields`)."""
    if from_query:
        value = _spelled(key, value)
    if key == "tooth":
        try:
            return teeth.tooth(value).fdi
        except InputError as e:
            raise UploadError("tooth", e.detail) from None
    if key == "operator_level":
        if value not in LEVELS:
            got = repr(value) if isinstance(value, str) else kind_of(value)
            raise UploadError("operator_level", f"must be 'expert' or 'student', got {got}")
        return value
    if key == "successful":
        if not isinstance(value, bool):
            got = repr(value) if isinstance(value, str) else kind_of(value)
            allowed = "true or false" + (' (or the strings "true", "false")'
                                         if from_query else "")
            raise UploadError("successful", f"must be {allowed}, got {got}")
        return value
    if key == "tooth_frame":
        return _tooth_frame(value)
    limit = _MAX_NOTES_CHARS if key == "notes" else _MAX_ID_CHARS
    return _string(key, value, limit, strip=key != "notes")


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
        Naming every offending key, unknown or repeated keys first, then the others in
        the order of :data:`METADATA_KEYS`: a missing key, an invalid tooth (the
        message of :func:`mdssb.teeth.tooth`), a wrong type, an empty or too long
        string, a level other than expert/student, a malformed tooth frame.
    """
    problems = Problems()
    problems.check(checked_object, json_object(raw, ""), "", METADATA_KEYS)
    out = {}
    for key in METADATA_KEYS:
        if key in _DEFAULTS and raw.get(key) is None:
            out[key] = _DEFAULTS[key]
        elif key not in raw:
            problems.add(key, "required")
        else:
            out[key] = problems.check(_value, key, raw[key], from_query)
    problems.raise_found()
    return out


def too_many(n: int) -> UploadError:
    return UploadError("samples.t", f"{n} samples; at most {MAX_SAMPLES} per upload")


def upload_from_arrays(meta: dict, arrays: dict[str, np.ndarray]) -> Upload:
    """An `Upload` from checked metadata (`metadata_fields`) and sample arrays.

    Every reader ends here (through `finish_upload`), and so does a live session kept
    as an extraction: the library's recording checks (`mdssb.validate_recording`) run
    on the arrays.

    Raises
    ------
    UploadError
        ``"samples.<array>"`` naming the array and sample at fault, or ``"samples"``
        for a fault of the whole recording.
    """
    return Upload(**meta, **checked_recording(arrays))


def finish_upload(problems: Problems, meta: dict | None,
                  arrays: dict[str, np.ndarray] | None) -> Upload:
    """The `Upload` of a reader, or every problem it found: ``problems`` so far,
    ``meta`` (None: it had problems) and the arrays read (None: reading them had
    problems, so the recording checks are not run either)."""
    recording = None if arrays is None else problems.check(checked_recording, arrays)
    problems.raise_found()
    return Upload(**meta, **recording)


def checked_recording(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The sample arrays after the library's recording checks, as an `Upload` holds
    them (see `upload_from_arrays`)."""
    if len(arrays["t"]) > MAX_SAMPLES:
        raise too_many(len(arrays["t"]))
    try:
        rec = validate_recording(
            arrays["t"], arrays["position"], arrays["quaternion"], arrays["force"],
            arrays["torque"],
        )
    except InputError as e:
        if e.field in SAMPLE_ARRAYS:
            raise UploadError(f"samples.{e.field}", e.detail) from None
        raise UploadError("samples", str(e)) from None
    # validate_recording divided every row by its norm; keep the rows that were unit.
    quaternion = unit_rows(np.asarray(arrays["quaternion"], dtype=np.float64))
    return {"t": rec.t, "position": rec.position, "quaternion": quaternion,
            "force": rec.force, "torque": rec.torque}
