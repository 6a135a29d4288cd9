"""`mdssb import`, `mdssb replay` and `mdssb demo` as a user runs them: real processes."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from support import expert_library_over_http, kill_all, start_service

from mdssb import synthetic
from service.live.transport import free_port

COLUMNS = ("t", "px", "py", "pz", "qw", "qx", "qy", "qz", "fx", "fy", "fz", "tx", "ty", "tz")


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    port, zenoh_port = free_port(), free_port()
    process = start_service(tmp_path_factory.mktemp("cli-service"), port, workers=1,
                            zenoh_port=zenoh_port)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        kill_all(process)


@pytest.fixture(scope="module")
def library_id(service):
    with httpx.Client(base_url=service, timeout=60) as client:
        return expert_library_over_http(client, n=12, seed=5)


def mdssb(*args, timeout=240) -> subprocess.CompletedProcess:
    env = {**os.environ, "MDSSB_TOKENS": ""}
    env.pop("MDSSB_URL", None)
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def write_csv(path: Path, e) -> None:
    columns = np.column_stack([e.t, e.position, e.quaternion, e.force, e.torque])
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows([repr(float(v)) for v in row] for row in columns)


def recordings_folder(folder: Path, n: int) -> list:
    folder.mkdir()
    made = [synthetic.extraction(code, seed=40 + k, duration_s=6.0)
            for k, code in enumerate((11, 36, 23, 45)[:n])]
    for k, e in enumerate(made):
        write_csv(folder / f"rec-{k}.csv", e)
    return made


def write_metadata(folder: Path, rows: list[dict]) -> None:
    with (folder / "metadata.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["file", "tooth", "operator", "operator_level",
                                          "successful", "specimen", "notes"])
        w.writeheader()
        w.writerows(rows)


def stored_by(url: str, operator: str) -> list[dict]:
    return httpx.get(f"{url}/v1/extractions", params={"operator": operator}).json()["items"]


def test_import_checks_everything_first_then_stores_each_file_once(service, tmp_path):
    folder = tmp_path / "recordings"
    made = recordings_folder(folder, 3)
    # True, as pandas writes it, is read as the service's true.
    rows = [{"file": f"rec-{k}.csv", "tooth": e.tooth, "operator": "importer",
             "operator_level": "expert", "successful": "True", "specimen": f"jaw-{k}",
             "notes": ""} for k, e in enumerate(made)]
    bad = [dict(r) for r in rows]
    bad[1]["tooth"] = "19"
    bad[2]["operator_level"] = "senior"
    write_metadata(folder, bad)
    out = mdssb("import", str(folder), "--url", service)
    assert out.returncode == 1
    assert "nothing was uploaded" in out.stderr
    assert "metadata.csv line 3 (rec-1.csv): tooth:" in out.stderr
    assert "metadata.csv line 4 (rec-2.csv): operator_level:" in out.stderr
    assert stored_by(service, "importer") == []

    write_metadata(folder, rows)
    out = mdssb("import", str(folder), "--url", service)
    assert out.returncode == 0, out.stderr
    assert "3 recordings: 3 new, 0 already stored" in out.stdout
    assert "rec-1.csv: stored as " in out.stdout
    first = stored_by(service, "importer")
    assert sorted(e["specimen"] for e in first) == ["jaw-0", "jaw-1", "jaw-2"]
    one = next(e for e in first if e["specimen"] == "jaw-1")
    samples = httpx.get(f"{service}/v1/extractions/{one['id']}/samples").json()
    assert np.array_equal(np.array(samples["t"]), made[1].t)  # bit for bit through CSV

    again = mdssb("import", str(folder), "--url", service)  # an interrupted import, re-run
    assert again.returncode == 0, again.stderr
    # The service answers a key it has seen with "Idempotent-Replayed": said as such.
    assert "3 recordings: 0 new, 3 already stored" in again.stdout, again.stdout
    assert "rec-1.csv: already stored as " in again.stdout
    assert sorted(e["id"] for e in stored_by(service, "importer")) == sorted(
        e["id"] for e in first)


def test_import_names_a_broken_recording_and_a_missing_file(service, tmp_path):
    folder = tmp_path / "broken"
    made = recordings_folder(folder, 2)
    lines = (folder / "rec-1.csv").read_text().splitlines()
    lines[50] = lines[50].replace(lines[50].split(",")[5], "nan", 1)
    (folder / "rec-1.csv").write_text("\n".join(lines) + "\n")
    write_metadata(folder, [
        {"file": "rec-0.csv", "tooth": made[0].tooth, "operator": "broken",
         "operator_level": "expert", "successful": "true", "specimen": "a"},
        {"file": "rec-1.csv", "tooth": made[1].tooth, "operator": "broken",
         "operator_level": "expert", "successful": "true", "specimen": "b"},
        {"file": "rec-9.csv", "tooth": 11, "operator": "broken",
         "operator_level": "expert", "successful": "true", "specimen": "c"},
    ])
    out = mdssb("import", str(folder), "--url", service)
    assert out.returncode == 1
    assert "(rec-1.csv): samples.quaternion" in out.stderr, out.stderr
    assert "file: rec-9.csv" in out.stderr
    assert stored_by(service, "broken") == []


def store(url: str, e, operator: str) -> dict:
    return httpx.post(f"{url}/v1/extractions", json={**e.to_dict(), "operator": operator},
                      timeout=60).json()


def assert_replayed(url: str, library_id: str, student: str, e, extraction_id: str) -> None:
    """One ended session of ``student`` with every sample of ``e`` stored, labelled in
    the tooth's frame as the stored recording ``extraction_id`` is."""
    sessions = httpx.get(f"{url}/v1/sessions", params={"student": student}).json()
    assert sessions["total"] == 1
    state = httpx.get(f"{url}/v1/sessions/{sessions['items'][0]['id']}").json()
    assert state["state"] == "ended"
    assert state["counts"]["stored"] == len(e.t)
    assert state["counts"]["duplicates"] == 0 and state["counts"]["rejected"] == 0
    # Labelled in the tooth's frame, as the stored recording is: the library's own
    # labels of the recording and the live ones agree.
    batch = httpx.get(f"{url}/v1/libraries/{library_id}/extractions/"
                      f"{extraction_id}/labels").json()["segment_labels"]
    live = state["labels"]["segment_labels"]
    assert len(live) == len(batch)
    assert np.mean(np.array(live) == np.array(batch)) >= 0.95


def test_replay_streams_a_stored_extraction_as_a_live_session(service, library_id):
    e = synthetic.extraction(21, seed=77, duration_s=8.0)
    extraction = store(service, e, "replayed")
    out = mdssb("replay", "--url", service, "--library", library_id, "--extraction",
                extraction["id"], "--student", "rehearsal", "--speed", "8")
    assert out.returncode == 0, out.stderr
    assert "windows of motion labelled" in out.stdout and "ended" in out.stdout
    assert_replayed(service, library_id, "rehearsal", e, extraction["id"])


def test_replay_streams_a_csv_recording_in_the_tooth_frame_given(service, library_id,
                                                                 tmp_path):
    e = synthetic.extraction(36, seed=78, duration_s=8.0)
    extraction = store(service, e, "replayed-csv")
    write_csv(tmp_path / "rec.csv", e)
    replay = ("replay", "--url", service, "--library", library_id, "--csv",
              str(tmp_path / "rec.csv"), "--student", "csv-rehearsal")
    out = mdssb(*replay, "--speed", "8")
    assert out.returncode == 2 and "--tooth is needed with --csv" in out.stderr
    out = mdssb(*replay, "--tooth", "36", "--tooth-frame", json.dumps(
        e.to_dict()["tooth_frame"]), "--speed", "8")
    assert out.returncode == 0, out.stderr
    assert "windows of motion labelled" in out.stdout and "ended" in out.stdout
    assert_replayed(service, library_id, "csv-rehearsal", e, extraction["id"])


def test_replay_with_a_students_token_is_that_students_sealed_session(tmp_path):
    port, zenoh_port = free_port(), free_port()
    process = start_service(tmp_path / "data", port, workers=1, zenoh_port=zenoh_port,
                            tokens="admin:cli-admin,student:cli-student:sara")
    url, admin = f"http://127.0.0.1:{port}", {"Authorization": "Bearer cli-admin"}
    try:
        with httpx.Client(base_url=url, timeout=60, headers=admin) as client:
            library_id = expert_library_over_http(client, n=12, seed=5)
            e = synthetic.extraction(21, seed=79, duration_s=6.0)
            extraction = client.post("/v1/extractions", json=e.to_dict()).json()
            out = mdssb("replay", "--url", url, "--token", "cli-student", "--library",
                        library_id, "--extraction", extraction["id"], "--speed", "8")
            assert out.returncode == 0, out.stderr
            (session,) = client.get("/v1/sessions", params={"student": "sara"}).json()["items"]
            state = client.get(f"/v1/sessions/{session['id']}").json()
            assert state["sealing"] == "mdssb.sealed.v1" and state["state"] == "ended"
            assert state["counts"]["stored"] == len(e.t) and state["counts"]["rejected"] == 0
            bad = mdssb("replay", "--url", url, "--token", "cli-student", "--library",
                        library_id, "--extraction", extraction["id"], "--zenoh-config",
                        str(tmp_path / "missing.json5"))
            assert bad.returncode == 2 and "--zenoh-config" in bad.stderr
    finally:
        kill_all(process)


@pytest.mark.timeout(420)
def test_demo_tells_the_whole_story_and_stops_its_service(tmp_path):
    figures = tmp_path / "figures"
    out = mdssb("demo", "--experts", "24", "--student-seconds", "8", "--speed", "4",
                "--output", str(figures), timeout=400)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    text = out.stdout
    for expected in ("Uploading 24 synthetic expert extractions", "MDSSB job",
                     "Prevalence", "unexplained", "windows of motion labelled",
                     "Feedback for the student",
                     "The service has stopped"):
        assert expected in text, expected
    assert (figures / "prevalence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (figures / "library.png").exists() and (figures / "segmentation-0.png").exists()
