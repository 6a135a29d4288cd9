"""ROS 2 over REST and Zenoh: an .mcap upload, and a session fed by a rig's ROS topics as
Zenoh's ROS 2 bridge forwards them (real Zenoh on loopback, in this process)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from types import SimpleNamespace

import numpy as np
import pytest
from ros_bags import recording_bag
from support import wait_until

from mdssb import synthetic
from service.ingest.rosbag_reader import read_bag
from service.tools.rig import ros_messages, rows_of

MCAP = {"content-type": "application/x-mcap"}
META = {"tooth": 36, "operator": "dr-ros", "operator_level": "expert", "successful": "true"}


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(36, seed=21, duration_s=12.0)


@pytest.fixture(scope="module")
def bag(recording, tmp_path_factory):
    return recording_bag(tmp_path_factory.mktemp("bag") / "b", recording)


def count(client) -> int:
    return client.get("/v1/extractions").json()["total"]


def test_an_mcap_upload_stores_the_pose_with_the_wrench_on_its_clock(client, bag):
    body = (bag / "b.mcap").read_bytes()
    r = client.post("/v1/extractions", params={**META, "pose_topic": "/lbr/state/pose",
                                               "wrench_topic": "/ft/wrench"},
                    content=body, headers=MCAP)
    assert r.status_code == 201, r.text
    stored = client.get(f"/v1/extractions/{r.json()['id']}/samples").json()
    want = read_bag(bag)
    assert r.json()["n_samples"] == len(want["t"]) and r.json()["tooth"] == 36
    for name, values in want.items():
        assert np.array_equal(np.asarray(stored[name]), values), name


def test_a_bad_mcap_upload_names_every_field_and_stores_nothing(client, bag):
    before = count(client)
    body = (bag / "b.mcap").read_bytes()
    r = client.post("/v1/extractions", params={**META, "operator_level": "guru",
                                               "pose_topic": "/ft/wrench", "frame_id": "x"},
                    content=body, headers=MCAP)
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert [e["field"] for e in r.json()["errors"]] == ["operator_level", "pose_topic"]
    assert "carries geometry_msgs/msg/WrenchStamped, not a pose" in r.json()["errors"][1][
        "detail"]
    r = client.post("/v1/extractions", params=META, content=body[:100], headers=MCAP)
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body"
    r = client.post("/v1/extractions", params={**META, "frame_id": "world"}, content=body,
                    headers=MCAP)
    assert [e["field"] for e in r.json()["errors"]] == ["frame_id", "frame_id"]
    assert count(client) == before


ROS = {"pose_key": "rig7/lbr/state/pose", "wrench_key": "rig7/ft/wrench"}


def start(client, library_id, ros, **extra):
    return client.post("/v1/sessions", json={"library_id": library_id, "tooth": 36,
                                             "student": "student-ros", "ros": ros, **extra})


@pytest.mark.parametrize(("ros", "field"), [
    ({"pose_key": "rig/*/pose", "wrench_key": "rig/w"}, "ros.pose_key"),
    ({"pose_key": "/lbr/state/pose", "wrench_key": "rig/w"}, "ros.pose_key"),
    ({"pose_key": "rig/p", "wrench_key": "mdssb/sessions/x/samples"}, "ros.wrench_key"),
    ({"pose_key": "rig/p", "wrench_key": "rig/p"}, "ros.wrench_key"),
    ({"pose_key": "rig/p", "wrench_key": "rig/w", "pose_type": "geometry_msgs/msg/Pose"},
     "ros.pose_type"),
    ({"pose_key": "rig/p"}, "ros.wrench_key"),
    ({"pose_key": "@/router", "wrench_key": "rig/w"}, "ros.pose_key"),
    ({"pose_key": "rig/p", "wrench_key": "rig/@w"}, "ros.wrench_key"),
    ({"pose_key": "rig/p\x00", "wrench_key": "rig/w"}, "ros.pose_key"),
    ({"pose_key": "rig/p", "wrench_key": "rig/w\n"}, "ros.wrench_key"),
])
def test_a_session_refuses_ros_keys_it_cannot_take_naming_the_field(client, library_id, ros,
                                                                     field):
    before = client.get("/v1/sessions").json()["total"]
    r = start(client, library_id, ros)
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == field, r.json()
    assert client.get("/v1/sessions").json()["total"] == before


def labelled(client, session_id) -> list[int]:
    return client.get(f"/v1/sessions/{session_id}").json()["labels"]["segment_labels"]


def test_a_session_fed_by_ros_topics_labels_as_its_sample_rows_would(client, library_id,
                                                                     recording, bag, rig):
    fed = start(client, library_id, ROS)
    assert fed.status_code == 201, fed.text
    fed = fed.json()
    assert fed["ros"] == {**ROS, "pose_type": "geometry_msgs/msg/PoseStamped",
                          "frame_id": None}
    # One key feeds one session at a time.
    again = start(client, library_id, {"pose_key": ROS["pose_key"], "wrench_key": "rig8/w"})
    assert again.status_code == 409 and again.json()["errors"][0]["field"] == "ros.pose_key"
    rows = start(client, library_id, None).json()  # the same recording as sample rows
    arrays = read_bag(bag)
    rig.stream_ros({"pose": ROS["pose_key"], "wrench": ROS["wrench_key"]},
                   ros_messages(recording), speed=0)
    rig.stream(rows["id"], rows_of(SimpleNamespace(**arrays)), batch=20, speed=0)
    n = len(arrays["t"])
    wait_until(lambda: all(client.get(f"/v1/sessions/{s['id']}").json()["counts"]["stored"]
                           == n for s in (fed, rows)), "every sample stored", timeout=60)
    # Samples on the rig's sample key of a ROS-fed session are refused, not stored.
    rig.send(fed["id"], rows_of(recording)[:5].astype("<f8").tobytes())
    wait_until(lambda: client.get(f"/v1/sessions/{fed['id']}").json()["counts"][
        "rejected"] >= 1, "the sample rows refused", timeout=30)
    for s in (fed, rows):
        assert client.post(f"/v1/sessions/{s['id']}/end").status_code == 200
    live, batch = labelled(client, fed["id"]), labelled(client, rows["id"])
    assert len(live) == len(batch) >= 10
    assert np.mean(np.asarray(live) == np.asarray(batch)) >= 0.99
    state = client.get(f"/v1/sessions/{fed['id']}").json()
    assert state["counts"]["stored"] == n and state["counts"]["gaps"] == 0
    promoted = client.post(f"/v1/sessions/{fed['id']}/promote", json={"successful": True})
    assert promoted.status_code == 201, promoted.text
    samples = client.get(f"/v1/extractions/{promoted.json()['id']}/samples").json()
    for name, values in arrays.items():  # bit for bit what the bag import stores
        assert np.array_equal(np.asarray(samples[name]), values), name
    # Ended, the keys are free for the next session.
    nxt = start(client, library_id, ROS)
    assert nxt.status_code == 201, nxt.text
    assert client.post(f"/v1/sessions/{nxt.json()['id']}/end").status_code == 200


def test_empty_puts_on_a_ros_key_cost_no_other_session_a_sample(client, library_id, rig,
                                                               recording):
    """Anyone who may put on a ROS key may put nothing on it: refused, one by one."""
    fed = start(client, library_id, {"pose_key": "rig9/p", "wrench_key": "rig9/w"}).json()
    other = start(client, library_id, None).json()
    publisher = rig.session.declare_publisher("rig9/p")
    wait_until(lambda: publisher.matching_status.matching, "the service's subscriber",
               timeout=10)
    rows = rows_of(recording)[:600]
    for lo in range(0, len(rows), 20):
        for _ in range(10):
            publisher.put(b"")
        rig.stream(other["id"], rows[lo:lo + 20], batch=20, speed=0)
    wait_until(lambda: client.get(f"/v1/sessions/{other['id']}").json()["counts"][
        "stored"] == 600, "the other session's samples", timeout=30)
    wait_until(lambda: client.get(f"/v1/sessions/{fed['id']}").json()["counts"][
        "rejected"] == 300, "every empty put refused", timeout=30)
    publisher.undeclare()
    for s in (fed, other):
        assert client.post(f"/v1/sessions/{s['id']}/end").status_code == 200


def test_concurrent_starts_naming_one_key_give_it_to_one_session(client, library_id):
    ros = {"pose_key": "rig10/p", "wrench_key": "rig10/w"}
    with ThreadPoolExecutor(6) as pool:
        answers = list(pool.map(lambda _: start(client, library_id, ros), range(6)))
    assert sorted(r.status_code for r in answers) == [201, 409, 409, 409, 409, 409]
    refused = [r.json() for r in answers if r.status_code == 409]
    assert all(r["errors"][0]["field"] == "ros.pose_key" for r in refused)
    won = next(r.json() for r in answers if r.status_code == 201)
    assert client.post(f"/v1/sessions/{won['id']}/end").status_code == 200
    again = start(client, library_id, ros)
    assert again.status_code == 201, again.text
    assert client.post(f"/v1/sessions/{again.json()['id']}/end").status_code == 200
