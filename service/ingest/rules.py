"""What an extraction must be to be stored: its metadata, its arrays, the limits.

Every reader (`service.ingest.json_reader`, `csv_reader`, `npz_reader`) ends in
`upload_from_arrays`, so one set of rules holds whatever the form of the upload.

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
from service.ingest._values import COMPONENTS, checked_object, kind_of, loads, numbers
from service.ingest.errors import UploadError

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
    out = {}
    for key, n in (("position", 3), ("quaternion", 4)):
        field = f"tooth_frame.{key}"
        arr = numbers(field, frame[key], 1, item="value")
        if arr.shape != (n,):
            raise UploadError(field, f"expected {n} numbers{COMPONENTS[n]}, got {len(arr)}")
        if not np.isfinite(arr).all():
            raise UploadError(field, f"value {int(np.argmax(~np.isfinite(arr)))} is not finite")
        out[key] = arr
    if np.linalg.norm(out["quaternion"]) < _MIN_QUATERNION_NORM:
        raise UploadError(
            "tooth_frame.quaternion", "norm below 0.5; a rotation needs a unit quaternion"
        )
    out["quaternion"] = unit_rows(out["quaternion"][None])[0]
    return {key: arr.tolist() for key, arr in out.items()}


def _string(raw: dict, key: str, limit: int, *, strip: bool, required: bool) -> str:
    value = raw.get(key)
    if value is None and not required:
        return ""
    if not isinstance(value, str):
        raise UploadError(key, f"expected a string, got {kind_of(value)}")
    if strip:
        value = value.strip()
    if required and not value:
        raise UploadError(key, "must not be empty")
    if len(value) > limit:
        raise UploadError(key, f"at most {limit} characters, got {len(value)}")
    return value


def query_spellings(raw: dict) -> dict:
    """Query-parameter spellings of metadata: ``"true"``/``"false"`` and a JSON
    ``tooth_frame``."""
    raw = dict(raw)
    if isinstance(raw.get("successful"), str) and raw["successful"] in ("true", "false"):
        raw["successful"] = raw["successful"] == "true"
    if isinstance(raw.get("tooth_frame"), str):
        raw["tooth_frame"] = loads(raw["tooth_frame"], "tooth_frame")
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
        raw = query_spellings(raw)
    raw = checked_object(raw, "", METADATA_KEYS, REQUIRED_METADATA)
    try:
        fdi = teeth.tooth(raw["tooth"]).fdi
    except InputError as e:
        raise UploadError("tooth", e.detail) from None
    level = raw["operator_level"]
    if level not in LEVELS:
        got = repr(level) if isinstance(level, str) else kind_of(level)
        raise UploadError("operator_level", f"must be 'expert' or 'student', got {got}")
    successful = raw["successful"]
    if not isinstance(successful, bool):
        got = repr(successful) if isinstance(successful, str) else kind_of(successful)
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


def too_many(n: int) -> UploadError:
    return UploadError("samples.t", f"{n} samples; at most {MAX_SAMPLES} per upload")


def upload_from_arrays(meta: dict, arrays: dict[str, np.ndarray]) -> Upload:
    """An `Upload` from checked metadata (`metadata_fields`) and sample arrays.

    Every reader ends here, and so does a live session kept as an extraction: the
    library's recording checks (`mdssb.validate_recording`) run on the arrays.

    Raises
    ------
    UploadError
        ``"samples.<array>"`` naming the array and sample at fault, or ``"samples"``
        for a fault of the whole recording.
    """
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
    return Upload(
        **meta, t=rec.t, position=rec.position, quaternion=quaternion, force=rec.force,
        torque=rec.torque,
    )
