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
from service.ingest.errors import UploadError
from service.ingest.rules import (
    Upload,
    metadata_fields,
    query_spellings,
    too_many,
    upload_from_arrays,
)

# The embedded metadata holds at most a few short strings and 10,000 characters of notes.
_MAX_METADATA_BYTES = 1 << 20


# What a damaged or exotic zip member raises on reading (encrypted: RuntimeError, unknown
# compression: NotImplementedError).
_ZIP_ERRORS = (ValueError, OSError, EOFError, RuntimeError, NotImplementedError,
               zipfile.BadZipFile)


def _npz_headers(archive: zipfile.ZipFile) -> dict[str, tuple[tuple, np.dtype]]:
    """Shape and dtype of every member, read from the ``.npy`` headers alone."""
    members = {}
    for info in archive.infolist():
        name = info.filename.removesuffix(".npy")
        if name not in SAMPLE_ARRAYS and name != "metadata":
            raise UploadError(
                f"samples.{name}", "unknown array; expected " + ", ".join(SAMPLE_ARRAYS)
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
        :func:`metadata_fields`.
    """
    try:
        archive = zipfile.ZipFile(io.BytesIO(body))
    except (*_ZIP_ERRORS, TypeError):
        raise UploadError("body", "not an .npz archive (a zip of .npy arrays)") from None
    with archive:
        members = _npz_headers(archive)
        for name, width in SAMPLE_ARRAYS.items():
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
            if shape[0] > rules.MAX_SAMPLES:
                raise too_many(shape[0])
        n = members["t"][0][0]
        for name in SAMPLE_ARRAYS:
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
            for name in SAMPLE_ARRAYS:
                try:
                    arrays[name] = np.ascontiguousarray(npz[name], dtype=np.float64)
                except _ZIP_ERRORS as e:
                    raise UploadError(f"samples.{name}", f"not a readable array ({e})") from None
    if embedded:
        merged = {**embedded, **query_spellings(metadata)}
        meta = metadata_fields(merged)
    else:
        meta = metadata_fields(metadata, from_query=True)
    return upload_from_arrays(meta, arrays)
