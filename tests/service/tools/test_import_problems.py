"""`mdssb import` names every problem of every file before it uploads anything."""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from mdssb import synthetic
from service import cli
from service.live.transport import free_port
from service.tools import importer

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"

COLUMNS = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz", "fx", "fy", "fz", "tx", "ty", "tz")


def write_recording(path: Path, header=COLUMNS, bad_cell: int | None = None) -> None:
    e = synthetic.extraction(21, seed=9, duration_s=5.0)
    rows = np.column_stack([e.t, e.position, e.quaternion, e.force, e.torque]).tolist()
    if bad_cell is not None:
        rows[bad_cell][1] = "oops"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def import_args(folder: Path, url: str) -> argparse.Namespace:
    """What `mdssb import FOLDER --url URL` parses to."""
    return cli.build_parser().parse_args(["import", str(folder), "--url", url])


def write_metadata(folder: Path, rows: list[dict]) -> None:
    with (folder / "metadata.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["file", "tooth", "operator", "operator_level",
                                          "successful"])
        w.writeheader()
        w.writerows(rows)


def test_every_problem_of_each_file_is_planned_as_one_line(tmp_path):
    write_recording(tmp_path / "good.csv")
    write_recording(tmp_path / "cells.csv", bad_cell=40)
    write_recording(tmp_path / "header.csv", header=(*COLUMNS[:-1], "tq"))
    write_metadata(tmp_path, [
        {"file": "good.csv", "tooth": 21, "operator": "a", "operator_level": "expert",
         "successful": "true"},
        # The metadata: three problems, and a bad cell in the recording.
        {"file": "cells.csv", "tooth": 19, "operator": "", "operator_level": "guru",
         "successful": "true"},
        {"file": "header.csv", "tooth": 21, "operator": "b", "operator_level": "expert",
         "successful": "perhaps"},
        {"file": "gone.csv", "tooth": 56, "operator": "c", "operator_level": "expert",
         "successful": "true"},
    ])
    planned, problems = importer.plan(tmp_path)
    assert [p.path.name for p in planned] == ["good.csv"]
    cells = [p for p in problems if "(cells.csv)" in p]
    assert [p.split(": ")[1] for p in cells] == [
        "tooth", "operator", "operator_level", "samples.position"]
    assert "line 42" in cells[-1]
    header = [p.split(": ")[1] for p in problems if "(header.csv)" in p]
    assert header == ["successful", "header", "samples.torque"]
    gone = [p for p in problems if "gone.csv" in p]
    assert len(gone) == 2 and "tooth" in gone[0] and "file: gone.csv" in gone[1]


def test_the_command_prints_every_problem_and_uploads_nothing(tmp_path, capsys):
    write_recording(tmp_path / "one.csv")
    write_metadata(tmp_path, [{"file": "one.csv", "tooth": 19, "operator_level": "guru",
                               "successful": "true"}])
    args = import_args(tmp_path, "http://127.0.0.1:9")
    assert importer.run(args) == 1
    err = capsys.readouterr().err
    assert "3 problem(s)" in err
    for field in ("tooth", "operator", "operator_level"):
        assert f"(one.csv): {field}: " in err, err


def test_a_stopped_service_is_one_clear_line_at_once_not_a_retried_error_per_file(capsys):
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    started = time.monotonic()
    assert cli.main(["import", str(EXAMPLES / "recordings"), "--url", url]) == 1
    assert cli.main(["replay", "--url", url, "--library", "l", "--extraction", "e"]) == 1
    # The SDK would retry each upload with backoff (3.5 s a file); the probe does not.
    assert time.monotonic() - started < 3
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        f'mdssb import: nothing was uploaded; cannot reach the service at {url}: is '
        '"mdssb serve" running there? (set --url or MDSSB_URL)',
        f'mdssb replay: cannot reach the service at {url}: is "mdssb serve" running '
        'there? (set --url or MDSSB_URL)']



def test_a_service_gone_during_the_import_stops_it_at_the_first_file(monkeypatch, capsys):
    import mdssb_client

    class NoRetries(mdssb_client.Client):
        def __init__(self, *args, **kw):
            super().__init__(*args, **{**kw, "retries": 0})

    # Up when asked, gone by the first upload.
    monkeypatch.setattr(importer, "unreachable", lambda *args, **kw: None)
    monkeypatch.setattr(mdssb_client, "Client", NoRetries)
    url = f"http://127.0.0.1:{free_port()}"
    args = import_args(EXAMPLES / "recordings", url)
    assert importer.run(args) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == ["  incisor-11.csv: not stored",
                   "mdssb import: stopped after 0 of 3 recordings (0 new, 0 already stored); "
                   f'cannot reach the service at {url}: is "mdssb serve" running there? '
                   "(set --url or MDSSB_URL)"]
