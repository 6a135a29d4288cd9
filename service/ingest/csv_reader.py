"""CSV uploads: a header row, then one row per sample; metadata as query parameters.

* CSV: comma-separated, UTF-8 (a BOM is allowed), ``\\n`` or ``\\r\\n`` line ends,
  header row required, column names case-insensitive and in any order. Unknown or
  repeated columns are an error naming them (field ``"header"``): a column the
  service would drop is data the uploader believed stored. Blank lines are skipped;
  cells must be plain decimal numbers (``nan``/``inf`` parse but are then rejected
  as not finite). Errors name the file's line (the header is line 1) and the sample.
"""

from __future__ import annotations

import io
import re
import warnings

import numpy as np

from mdssb import SAMPLE_ARRAYS
from service.ingest import rules
from service.ingest.errors import Problems, UploadError
from service.ingest.rules import Upload, finish_upload, metadata_fields

#: CSV columns and the array each one fills, in storage order.
CSV_COLUMNS = {
    "t": ("t", 0),
    "px": ("position", 0), "py": ("position", 1), "pz": ("position", 2),
    "qw": ("quaternion", 0), "qx": ("quaternion", 1), "qy": ("quaternion", 2),
    "qz": ("quaternion", 3),
    "fx": ("force", 0), "fy": ("force", 1), "fz": ("force", 2),
    "tx": ("torque", 0), "ty": ("torque", 1), "tz": ("torque", 2),
}

# What numpy's CSV reader accepts as a number; used only to find the offending cell
# after it failed, so that the error can name it.
_CSV_NUMBER = re.compile(
    r"\s*[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf|infinity)\s*", re.IGNORECASE
)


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
        The metadata's problems come with the body's, and every problem of the header
        at once; of the rows, the first bad one is named.
    """
    problems = Problems()
    meta = problems.check(metadata_fields, metadata, from_query=True)
    return finish_upload(problems, meta, problems.check(_arrays, body))


def _arrays(body) -> dict[str, np.ndarray]:
    """The sample arrays of a CSV body; every problem of its header at once."""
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
    problems = Problems()
    unknown = [name for name in names if name not in CSV_COLUMNS]
    if unknown:
        s = "s" if len(unknown) > 1 else ""
        problems.add(
            "header", f"unknown column{s} {', '.join(map(repr, unknown))}; expected {expected}"
        )
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        problems.add("header", "repeated column " + ", ".join(map(repr, repeated)))
    for name, (array, _) in CSV_COLUMNS.items():
        if name not in names:
            problems.add(f"samples.{array}", f"CSV column {name!r} is missing")
    problems.raise_found()

    if rest.strip():
        try:
            with warnings.catch_warnings():
                # Blank lines are skipped, and not counting them towards max_rows is
                # what is wanted; numpy warns about that change of behaviour.
                warnings.filterwarnings("ignore", "Input line", UserWarning)
                # One row past the limit is enough to know the upload is too large.
                data = np.loadtxt(io.StringIO(rest, newline=None), delimiter=",",
                                  dtype=np.float64, comments=None, ndmin=2,
                                  max_rows=rules.MAX_SAMPLES + 1)
        except ValueError as e:
            _csv_cell_error(text.splitlines(), names, e)
        if data.shape[1] != len(names):
            # Every row is as wide as every other, but not as the header: numpy reads
            # that without complaint, and a column would be dropped or indexed past.
            _csv_cell_error(text.splitlines(), names, ValueError(
                f"{data.shape[1]} cells a row; the header has {len(names)}"))
    else:
        data = np.empty((0, len(names)))
    if len(data) > rules.MAX_SAMPLES:
        raise UploadError("samples.t", f"more than {rules.MAX_SAMPLES} samples per upload")
    column = {name: i for i, name in enumerate(names)}
    arrays = {}
    for array, width in SAMPLE_ARRAYS.items():
        cols = [column[name] for name, (a, _) in CSV_COLUMNS.items() if a == array]
        arrays[array] = np.ascontiguousarray(data[:, cols[0]] if width == 1 else data[:, cols])
    return arrays
