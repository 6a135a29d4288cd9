"""`mdssb import` of rosbag2 recordings, bag folders and .mcap files, into a real service."""

from __future__ import annotations

import csv
from pathlib import Path

import httpx
import numpy as np
import pytest
from ros_bags import TRANSFORM, recording_bag
from support import kill_all, start_service

from mdssb import synthetic
from service import cli
from service.ingest.rosbag_reader import read_bag, topics
from service.live.transport import free_port
from service.tools import importer

COLUMNS = ["file", "tooth", "operator", "operator_level", "successful", "pose_topic",
           "frame_id"]


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    port = free_port()
    process = start_service(tmp_path_factory.mktemp("svc"), port, workers=0)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        kill_all(process)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """A folder of two bags: an SQLite bag folder, and an .mcap file of a TransformStamped
    pose in the frame "world"."""
    folder = tmp_path_factory.mktemp("bags")
    recording_bag(folder / "molar", synthetic.extraction(36, seed=4, duration_s=8.0),
                  "sqlite3")
    made = recording_bag(folder / "tmp", synthetic.extraction(11, seed=5, duration_s=6.0),
                         pose_type=TRANSFORM, frame_id="world")
    (made / "tmp.mcap").rename(folder / "incisor.mcap")
    return folder


def write_metadata(folder: Path, rows: list[dict]) -> None:
    with (folder / "metadata.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)


def args(folder, url, **options):
    """What `mdssb import FOLDER --url URL --option value ...` parses to."""
    flags = [part for name, value in options.items()
             for part in (f"--{name.replace('_', '-')}", value)]
    return cli.build_parser().parse_args(["import", str(folder), "--url", url, *flags])


ROWS = [{"file": "molar", "tooth": 36, "operator": "ros-rig", "operator_level": "expert",
         "successful": "true"},
        {"file": "incisor.mcap", "tooth": 11, "operator": "ros-rig",
         "operator_level": "expert", "successful": "true", "frame_id": "world"}]


def test_bags_are_checked_then_each_stored_once_as_read(service, folder, capsys):
    write_metadata(folder, [ROWS[0], {**ROWS[1], "frame_id": "", "pose_topic": "/gone"}])
    assert importer.run(args(folder, service)) == 1
    err = capsys.readouterr().err
    assert "nothing was uploaded; 1 problem(s)" in err
    assert "metadata.csv line 3 (incisor.mcap): pose_topic: no topic '/gone' in the bag" in err
    write_metadata(folder, ROWS)
    assert importer.run(args(folder, service)) == 0
    out = capsys.readouterr().out
    assert "2 recordings: 2 new, 0 already stored" in out
    stored = httpx.get(f"{service}/v1/extractions", params={"operator": "ros-rig"}).json()
    by_tooth = {e["tooth"]: e for e in stored["items"]}
    for tooth, path, frame in ((36, folder / "molar", None), (11, folder / "incisor.mcap",
                                                            "world")):
        samples = httpx.get(f"{service}/v1/extractions/{by_tooth[tooth]['id']}/samples"
                            ).json()
        for name, values in read_bag(path, frame_id=frame).items():
            assert np.array_equal(np.asarray(samples[name]), values), (tooth, name)
    assert importer.run(args(folder, service)) == 0  # a re-run stores nothing twice
    assert "2 recordings: 0 new, 2 already stored" in capsys.readouterr().out


def test_options_name_the_topics_of_every_row_that_names_none(service, folder, capsys):
    write_metadata(folder, [{**ROWS[1], "frame_id": "", "operator": "ros-options"}])
    assert importer.run(args(folder, service, frame_id="world",
                             pose_topic="/lbr/state/pose")) == 0
    assert "1 new" in capsys.readouterr().out
    assert importer.run(args(folder, service, frame_id="tool0")) == 1
    assert "(incisor.mcap): frame_id: /lbr/state/pose is in frame 'world', not frame_id " \
           "'tool0'" in capsys.readouterr().err


def test_list_topics_shows_what_a_bag_holds(folder, capsys):
    assert cli.main(["import", str(folder / "molar"), "--list-topics"]) == 0
    n = {t.name: t.count for t in topics(folder / "molar")}
    assert n["/lbr/state/pose"] == 800 and n["/ft/wrench"] > 7900
    assert capsys.readouterr().out.splitlines() == [
        f"/ft/wrench       geometry_msgs/msg/WrenchStamped  {n['/ft/wrench']} messages  "
        "(a wrench: --wrench-topic)",
        "/lbr/state/pose  geometry_msgs/msg/PoseStamped  800 messages  (a pose: --pose-topic)"]
    assert cli.main(["import", str(folder / "nothing-here"), "--list-topics"]) == 1
    assert "not a rosbag2 recording" in capsys.readouterr().err
