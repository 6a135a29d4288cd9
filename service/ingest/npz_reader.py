"""npz uploads: a numpy archive of the five arrays; metadata as query parameters and
optionally in the archive's ``metadata`` member.

* npz: read with ``allow_pickle=False``; each member's ``.npy`` header is checked
  (names, dtype, shape, size) before anything is decompressed, so a small archive
  cannot expand into gigabytes. Arrays must be real numeric (float, int, uint);
  unknown members are an error. The ``metadata`` member is a JSON object in a string
  array (0-d or one element); keys given in the ``metadata`` argument win over it.
"""

from __future__ import annotations

import io
import math
import zipfile

import numpy as np

from mdssb import SAMPLE_ARRAYS
from service.ingest import rules
from service.ingest._values import kind_of, loads
from service.ingest.errors import Problems, UploadError
from service.ingest.rules import (
    Upload,
    finish_upload,
    metadata_fields,
    query_spellings,
    too_many,
)

# The embedded metadata holds at most a few short strings and 10,000 characters of notes.
_MAX_METADATA_BYTES = 1 << 20


# What a damaged or exotic zip member raises on reading (encrypted: RuntimeError, unknown
# compression: NotImplementedError).
_ZIP_ERRORS = (ValueError, OSError, EOFError, RuntimeError, NotImplementedError,
               zipfile.BadZipFile)


def _npz_headers(archive: zipfile.ZipFile, problems: Problems
                 ) -> dict[str, tuple[tuple, np.dtype]]:
    """Shape and dtype of every member, read from the ``.npy`` headers alone; the
    members at fault are left out, their problems added to ``problems``."""
    members, seen = {}, set()
    for info in archive.infolist():
        name = info.filename.removesuffix(".npy")
        if name not in SAMPLE_ARRAYS and name != "metadata":
            problems.add(
                f"samples.{name}", "unknown array; expected " + ", ".join(SAMPLE_ARRAYS)
                + " and optionally metadata"
            )
            continue
        field = "metadata" if name == "metadata" else f"samples.{name}"
        if name in seen:
            problems.add(field, "stored more than once in the archive")
            members.pop(name, None)
            continue
        seen.add(name)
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
            problems.add(field, f"not a readable .npy array ({e})")
            continue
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
    value = loads(text, "metadata")  # json decodes bytes as UTF-8 itself
    if not isinstance(value, dict):
        raise UploadError("metadata", f"expected a JSON object, got {kind_of(value)}")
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
        :func:`metadata_fields`. Every member at fault is named, with the metadata's
        problems.
    """
    try:
        archive = zipfile.ZipFile(io.BytesIO(body))
    except (*_ZIP_ERRORS, TypeError):
        raise UploadError("body", "not an .npz archive (a zip of .npy arrays)") from None
    problems = Problems()
    with archive:
        present = {info.filename.removesuffix(".npy") for info in archive.infolist()}
        members = _npz_headers(archive, problems)
        for name, width in SAMPLE_ARRAYS.items():
            if name not in present:
                problems.add(f"samples.{name}", "array missing from the archive")
            elif name in members:
                problems.check(_array_header, name, width, *members[name])
        n = None if problems else members["t"][0][0]
        for name in () if problems else SAMPLE_ARRAYS:
            if members[name][0][0] != n:
                problems.add(
                    f"samples.{name}", f"has {members[name][0][0]} rows but t has {n} samples"
                )
        arrays, embedded = None, None if "metadata" in present else {}
        # Nothing is decompressed when the headers are at fault, unless to read metadata.
        if not problems or "metadata" in members:
            try:
                npz = np.load(io.BytesIO(body), allow_pickle=False)
            except _ZIP_ERRORS as e:
                raise UploadError("body", f"not a readable .npz archive ({e})") from None
            with npz:
                arrays = None if problems else problems.check(_read_arrays, npz)
                if "metadata" in members:
                    embedded = problems.check(_npz_metadata, npz, *members["metadata"])
    if embedded is None:  # the entry is at fault: what it would have said is unknown
        meta = None
    elif embedded:
        spelled = problems.check(query_spellings, metadata)
        meta = None if spelled is None else problems.check(metadata_fields,
                                                            {**embedded, **spelled})
    else:
        meta = problems.check(metadata_fields, metadata, from_query=True)
    return finish_upload(problems, meta, arrays)


def _array_header(name: str, width: int, shape: tuple, dtype: np.dtype) -> None:
    """Refuse a member whose header is not that of the array ``name``."""
    field = f"samples.{name}"
    if dtype.hasobject:
        raise UploadError(field, "object arrays are refused (they would need pickle)")
    if dtype.kind not in "fiu" or dtype.itemsize > 8:
        raise UploadError(field, f"dtype {dtype} is not a real number type")
    want = "(T,)" if width == 1 else f"(T, {width})"
    if len(shape) != (1 if width == 1 else 2) or (width > 1 and shape[1] != width):
        raise UploadError(field, f"expected shape {want}, got {shape}")
    if shape[0] > rules.MAX_SAMPLES:
        raise too_many(shape[0])


def _read_arrays(npz) -> dict[str, np.ndarray]:
    problems, arrays = Problems(), {}
    for name in SAMPLE_ARRAYS:
        try:
            arrays[name] = np.ascontiguousarray(npz[name], dtype=np.float64)
        except _ZIP_ERRORS as e:
            problems.add(f"samples.{name}", f"not a readable array ({e})")
    problems.raise_found()
    return arrays
