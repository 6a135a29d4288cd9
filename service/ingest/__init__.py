"""Turning an uploaded extraction into validated float64 arrays; no web or database code.

The body of ``POST /v1/extractions`` arrives in one of three forms (docs/api.md):

* JSON (`parse_json`): metadata and ``samples`` in one object;
* CSV (`parse_csv`): one row per sample, metadata from the query parameters;
* npz (`parse_npz`): a numpy archive of the five arrays, metadata from the query
  parameters and optionally from a ``metadata`` entry in the archive;
* MCAP (`parse_mcap`): a rosbag2 recording in one ``.mcap`` file, its pose and wrench
  topics named by query parameters (`ROS_OPTIONS`) beside the metadata
  (`service.ingest.rosbag_reader`, which also reads bag folders: `parse_bag`).

Each reader returns an `Upload` or raises `UploadError`, whose ``errors`` name every
problem found, each with the field to fix (``field`` and ``detail`` are the first);
the API turns it into a problem+json 422 with ``errors: [{"field": ..., "detail":
...}, ...]``. What an upload must be, whatever its form, is in
`service.ingest.rules`.
"""

from service.ingest.csv_reader import CSV_COLUMNS, parse_csv
from service.ingest.errors import UploadError
from service.ingest.json_reader import parse_json
from service.ingest.npz_reader import parse_npz
from service.ingest.rosbag_reader import ROS_OPTIONS, parse_bag, parse_mcap
from service.ingest.rules import (
    LEVELS,
    METADATA_KEYS,
    Upload,
    metadata_fields,
    upload_from_arrays,
)

__all__ = [
    "CSV_COLUMNS",
    "LEVELS",
    "METADATA_KEYS",
    "ROS_OPTIONS",
    "Upload",
    "UploadError",
    "metadata_fields",
    "parse_csv",
    "parse_bag",
    "parse_json",
    "parse_mcap",
    "parse_npz",
    "upload_from_arrays",
]
