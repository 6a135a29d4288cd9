"""ROS 2 recordings: CDR decoding against rosbags, bags of both storages, every problem
named, and a live feed that makes the rows an imported bag holds."""

from __future__ import annotations

import shutil
import struct

import numpy as np
import pytest
from ros_bags import (
    POSE,
    STORE,
    TRANSFORM,
    TYPES,
    WRENCH,
    header,
    many_like,
    pose_message,
    recording_bag,
    vector,
    wrench_message,
    write_bag,
    write_mcap,
)

from mdssb import synthetic
from service.ingest import UploadError, _mcap, parse_bag, parse_mcap
from service.ingest import ros_messages as rm
from service.ingest.rosbag_reader import read_bag, topics
from service.live.ros_feed import RosFeed
from service.tools.rig import ros_messages

START = 1_700_000_000 * 10**9
META = {"tooth": "11", "operator": "dr-a", "operator_level": "expert", "successful": "true"}


def deserialised(payload: bytes, msgtype: str) -> tuple[int, str, np.ndarray]:
    """What rosbags reads from a message: stamp, frame id, values as a recording holds
    them (w first)."""
    m = STORE.deserialize_cdr(payload, msgtype)
    ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    if msgtype == WRENCH:
        f, t = m.wrench.force, m.wrench.torque
        return ns, m.header.frame_id, np.array([f.x, f.y, f.z, t.x, t.y, t.z])
    p, q = ((m.pose.position, m.pose.orientation) if msgtype == POSE
            else (m.transform.translation, m.transform.rotation))
    return ns, m.header.frame_id, np.array([p.x, p.y, p.z, q.w, q.x, q.y, q.z])


def transform_message(ns, xyz, xyzw, frame_id, child, little_endian=True) -> bytes:
    q = TYPES["geometry_msgs/msg/Quaternion"](x=xyzw[0], y=xyzw[1], z=xyzw[2], w=xyzw[3])
    m = TYPES[TRANSFORM](header=header(ns, frame_id), child_frame_id=child,
                         transform=TYPES["geometry_msgs/msg/Transform"](
                             translation=vector("Vector3", xyz), rotation=q))
    return bytes(STORE.serialize_cdr(m, TRANSFORM, little_endian=little_endian))


@pytest.mark.parametrize("msgtype", [POSE, TRANSFORM, WRENCH])
def test_decoding_many_at_once_reads_what_rosbags_reads(msgtype):
    rng = np.random.default_rng(5)
    payloads = []
    for k in range(300):
        ns = int(START + k * 7_000_001 + rng.integers(0, 10**6))
        frame = "f" * int(rng.integers(0, 12)) + ("é" if k % 7 == 0 else "")
        little = bool(k % 3)  # both byte orders in one call
        v = rng.normal(size=7) * 10.0 ** rng.integers(-6, 6)
        if msgtype == POSE:
            payloads.append(pose_message(ns, v[:3], v[3:], frame, little))
        elif msgtype == TRANSFORM:
            payloads.append(transform_message(ns, v[:3], v[3:], frame,
                                              "c" * int(rng.integers(0, 9)), little))
        else:
            payloads.append(wrench_message(ns, v[:3], v[3:6], frame, little))
    stream = rm.decode(payloads, msgtype)
    assert stream.problems == [] and len(stream) == 300
    assert np.array_equal(stream.index, np.arange(300))
    for k, payload in enumerate(payloads):
        ns, frame, values = deserialised(payload, msgtype)
        assert stream.stamp_ns[k] == ns
        assert stream.frame_ids[stream.frame_of[k]] == frame
        assert np.array_equal(stream.values[k], values)
    # Frame ids in order of first appearance, each once.
    firsts = list(dict.fromkeys(deserialised(p, msgtype)[1] for p in payloads))
    assert stream.frame_ids == firsts


def test_each_unreadable_message_is_named_and_the_others_read():
    good = wrench_message(START, [1, 2, 3], [4, 5, 6])
    nanosec = bytearray(good)
    nanosec[8:12] = (10**9).to_bytes(4, "little")
    no_nul = bytearray(good)
    no_nul[16 + len("ft_sensor")] = ord("x")
    payloads = [good, good[:30], b"\x01\x01\x00\x00" + good[4:], good + b"\0" * 8,
                bytes(nanosec), bytes(no_nul), b"", good]
    stream = rm.decode(payloads, WRENCH)
    assert list(stream.index) == [0, 7]
    reasons = dict(stream.problems)
    assert set(reasons) == {1, 2, 3, 4, 5, 6}
    assert "cut short" in reasons[1] and "not CDR" in reasons[2]
    assert reasons[3] == "8 bytes left over past its last field"
    assert "nanosec" in reasons[4] and "NUL" in reasons[5] and "too short" in reasons[6]
    assert rm.decode([], POSE).values.shape == (0, 7)


def test_the_wrench_is_interpolated_at_each_pose_from_the_two_samples_around_it():
    wrench_ns = np.array([1000, 2000, 4000], np.int64)
    wrench = np.array([[0.0] * 6, [10.0] * 6, [30.0] * 6])
    pose_ns = np.array([500, 1000, 1500, 3000, 4000, 4001], np.int64)
    inside, values = rm.wrench_at(pose_ns, wrench_ns, wrench)
    assert inside.tolist() == [False, True, True, True, True, False]
    assert values[:, 0].tolist() == [0.0, 5.0, 20.0, 30.0]
    # Seconds as sec + nanosec / 1e9, and disorder and gaps found where they are.
    assert rm.stamps_s(np.array([1_500_000_000], np.int64))[0] == 1.5
    assert rm.first_disorder(np.array([1, 2, 2, 3])) == 2
    assert rm.first_gap(np.array([0, 10, 20, 30, 200_000_000, 200_000_010])) == 4


@pytest.fixture(scope="module")
def recording():
    return synthetic.extraction(36, seed=12, duration_s=20.0)


@pytest.fixture(scope="module")
def bags(recording, tmp_path_factory):
    folder = tmp_path_factory.mktemp("bags")
    return {storage: recording_bag(folder / storage, recording, storage)
            for storage in ("mcap", "sqlite3")}


def expected_arrays(recording):
    """The samples of the recording's bag, read by rosbags and put on one clock by
    np.interp: the poses within the wrench's span, the wrench interpolated at them."""
    messages = ros_messages(recording)
    pose = [deserialised(p, POSE) for _, p in messages["pose"]]
    wrench = [deserialised(p, WRENCH) for _, p in messages["wrench"]]
    pose_ns = np.array([ns for ns, _, _ in pose])
    wrench_ns = np.array([ns for ns, _, _ in wrench])
    keep = (pose_ns >= wrench_ns[0]) & (pose_ns <= wrench_ns[-1])
    pv = np.array([v for _, _, v in pose])[keep]
    wv = np.array([v for _, _, v in wrench])
    at = [np.interp(pose_ns[keep] - wrench_ns[0], wrench_ns - wrench_ns[0], wv[:, j])
          for j in range(6)]
    return {"t": pose_ns[keep] / 1e9, "position": pv[:, :3], "quaternion": pv[:, 3:],
            "force": np.column_stack(at[:3]), "torque": np.column_stack(at[3:]),
            "n_wrench": len(wrench)}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "mcap file"])
def test_a_bag_of_either_storage_reads_as_its_recording(bags, recording, storage):
    path = bags["mcap"] / "mcap.mcap" if storage == "mcap file" else bags[storage]
    want = expected_arrays(recording)
    assert [(t.name, t.msgtype, t.count) for t in topics(path)] == [
        ("/ft/wrench", WRENCH, want["n_wrench"]), ("/lbr/state/pose", POSE, 2000)]
    arrays = read_bag(path)
    assert len(arrays["t"]) == 2000
    assert np.array_equal(arrays["position"], recording.position)
    assert np.array_equal(arrays["quaternion"], want["quaternion"])
    np.testing.assert_allclose(arrays["t"], want["t"], rtol=0, atol=1e-6)
    for name in ("force", "torque"):
        np.testing.assert_allclose(arrays[name], want[name], rtol=1e-9, atol=1e-9)
    upload = parse_bag(path, {**META, "pose_topic": "/lbr/state/pose"})
    assert upload.n_samples == 2000 and upload.tooth == 11


@pytest.mark.parametrize(("chunked", "compression"), [(True, "zstd"), (True, "lz4"),
                                                      (False, "none")])
def test_mcap_files_of_other_writers_read_alike(recording, bags, tmp_path, chunked,
                                                compression):
    """Compressed chunks, and a file without chunks, as the mcap library writes them."""
    messages = ros_messages(recording)
    path = write_mcap(tmp_path / "other.mcap", {
        "/lbr/state/pose": (POSE, messages["pose"]), "/ft/wrench": (WRENCH, messages[
            "wrench"])}, chunked=chunked, compression=compression)
    theirs, ours = read_bag(path), read_bag(bags["mcap"])
    for name, values in ours.items():
        assert np.array_equal(theirs[name], values), name


def test_a_transform_topic_is_a_pose_and_names_its_frame(recording, tmp_path):
    path = recording_bag(tmp_path / "tf", recording, wrench_hz=250.0, pose_type=TRANSFORM,
                         frame_id="world")
    arrays = read_bag(path, frame_id="world")
    assert np.array_equal(arrays["quaternion"], recording.quaternion)
    with pytest.raises(UploadError) as e:
        read_bag(path, frame_id="ft_sensor")
    assert [f for f, _ in e.value.errors] == ["frame_id", "frame_id"]
    assert "'world', not frame_id 'ft_sensor'" in e.value.errors[0][1]


def test_an_mcap_body_is_read_from_a_temporary_file_and_checked(bags, recording):
    body = (bags["mcap"] / "mcap.mcap").read_bytes()
    assert parse_mcap(body, META).n_samples == 2000
    with pytest.raises(UploadError) as e:
        parse_mcap(b"PAR1 not a bag", META)
    assert e.value.field == "body" and "MCAP" in e.value.detail
    with pytest.raises(UploadError) as e:
        parse_mcap(body, {**META, "tooth": "19", "wrench_topic": "/nope"})
    assert [f for f, _ in e.value.errors] == ["tooth", "wrench_topic"]
    n = len(ros_messages(recording)["wrench"])
    assert ("no topic '/nope' in the bag; the bag's topics: /ft/wrench (geometry_msgs/msg/"
            f"WrenchStamped, {n} messages)") in e.value.errors[1][1]


def problem_of(path, **options) -> tuple[str, str]:
    with pytest.raises(UploadError) as e:
        read_bag(path, **options)
    return e.value.field, e.value.detail


def short_stream(n=50, step=10_000_000, start=START):
    return start + np.arange(n, dtype=np.int64) * step


def pose_messages(stamps, frame_id="ft_sensor", position=(0.1, 0.0, 0.0)):
    return [(int(ns), pose_message(int(ns), position, (0, 0, 0, 1), frame_id))
            for ns in stamps]


def wrench_messages(stamps, frame_id="ft_sensor", force=(1.0, 2.0, 3.0)):
    return [(int(ns), wrench_message(int(ns), force, (0.1, 0.2, 0.3), frame_id))
            for ns in stamps]


def test_every_problem_of_a_bag_is_named_with_its_topic(tmp_path):
    stamps = short_stream()
    pose, wrench = pose_messages(stamps), wrench_messages(stamps)

    def bag(name, **topics):
        return write_bag(tmp_path / name, {k.replace("_", "/"): v for k, v in topics.items()})

    ok = {"_pose": (POSE, pose), "_wrench": (WRENCH, wrench)}
    assert len(read_bag(bag("ok", **ok))["t"]) == 50
    # A missing topic, a topic of another type, two of a kind, none of a kind.
    field, detail = problem_of(bag("a", **ok), pose_topic="/gone")
    assert field == "pose_topic" and "no topic '/gone'" in detail and "/pose (" in detail
    field, detail = problem_of(bag("b", **ok), pose_topic="/wrench")
    assert (field, detail) == ("pose_topic", "/wrench carries geometry_msgs/msg/WrenchStamped"
                               ", not a pose (geometry_msgs/msg/PoseStamped or geometry_msgs/"
                               "msg/TransformStamped)")
    field, detail = problem_of(bag("c", **ok, _pose2=(POSE, pose)))
    assert field == "pose_topic" and detail.startswith("several topics carry a pose")
    assert len(read_bag(bag("c2", **ok, _pose2=(POSE, pose)), pose_topic="/pose2")["t"]) == 50
    field, detail = problem_of(bag("d", _pose=(POSE, pose)))
    assert field == "wrench_topic" and detail.startswith("no topic carries a wrench")
    # A topic of a kind without messages is no topic of that kind; named, it is empty.
    field, detail = problem_of(bag("d2", _pose=(POSE, pose), _quiet=(WRENCH, [])))
    assert field == "wrench_topic" and detail.startswith("no topic carries a wrench")
    assert len(read_bag(bag("d3", **ok, _quiet=(WRENCH, [])))["t"]) == 50
    assert problem_of(bag("d4", **ok, _quiet=(WRENCH, [])), wrench_topic="/quiet") == (
        "wrench_topic", "no message on /quiet")
    # An empty bag; not a bag at all.
    assert problem_of(bag("e", _pose=(POSE, []), _wrench=(WRENCH, []))) == (
        "body", "e: the bag holds no messages")
    (tmp_path / "f").mkdir()
    assert problem_of(tmp_path / "f")[0] == "body"
    # Stamps out of order, a repeated stamp, a gap.
    swapped = pose[:10] + [pose[11], pose[10]] + pose[12:]
    field, detail = problem_of(bag("g", _pose=(POSE, swapped), _wrench=(WRENCH, wrench)))
    assert field == "pose_topic" and "message 11 on /pose is stamped 1700000000.100000000 s" \
        ", not after the one before it (1700000000.110000000 s)" in detail
    gap = pose_messages(np.concatenate([stamps[:20], stamps[20:] + 300_000_000]))
    field, detail = problem_of(bag("h", _pose=(POSE, gap), _wrench=(WRENCH, wrench_messages(
        short_stream(100)))))
    assert field == "pose_topic" and detail.startswith(
        "no message on /pose for 0.310 s after 1700000000.190000000 s (message 20)")
    # Frames: the wrench in another frame, a frame that changes, one named and not used.
    field, detail = problem_of(bag("i", _pose=(POSE, pose), _wrench=(WRENCH, wrench_messages(
        stamps, frame_id="tool0"))))
    assert field == "wrench_topic" and "in frame 'tool0', not the poses' frame 'ft_sensor'" \
        in detail
    mixed = pose[:25] + pose_messages(stamps[25:], frame_id="world")
    field, detail = problem_of(bag("j", _pose=(POSE, mixed), _wrench=(WRENCH, wrench)))
    assert field == "pose_topic" and "message 25 on /pose is in frame 'world'" in detail
    assert problem_of(bag("k", **ok), frame_id="world")[0] == "frame_id"
    # Millimetres and millinewtons; clocks that do not meet.
    field, detail = problem_of(bag("l", _pose=(POSE, pose_messages(stamps, position=(
        120.0, 0, 0))), _wrench=(WRENCH, wrench_messages(stamps, force=(9000.0, 0, 0)))))
    assert field == "pose_topic" and "reach 120 m" in detail
    late = wrench_messages(stamps + 3600 * 10**9)
    field, detail = problem_of(bag("m", _pose=(POSE, pose), _wrench=(WRENCH, late)))
    assert field == "wrench_topic" and detail.endswith("are both stamped with one clock?")
    # An unreadable message names its position on the topic.
    broken = pose[:5] + [(pose[5][0], pose[5][1][:40])] + pose[6:]
    field, detail = problem_of(bag("n", _pose=(POSE, broken), _wrench=(WRENCH, wrench)))
    assert field == "pose_topic" and detail.startswith("message 5 on /pose: 40 bytes: cut short")


def test_units_are_checked_for_the_wrench_too(tmp_path):
    stamps = short_stream()
    path = write_bag(tmp_path / "b", {"/p": (POSE, pose_messages(stamps)), "/w": (
        WRENCH, wrench_messages(stamps, force=(9000.0, 0.0, 0.0)))})
    field, detail = problem_of(path)
    assert field == "wrench_topic" and "forces on /w reach 9000 N" in detail


def test_a_ten_minute_bag_with_a_1khz_wrench_reads_whole(tmp_path):
    pose_ns = START + np.arange(60_000, dtype=np.int64) * 10_000_000
    wrench_ns = START + np.arange(600_000, dtype=np.int64) * 1_000_000 + 300_000
    rng = np.random.default_rng(2)
    position = rng.normal(size=(60_000, 3)) * 0.01
    wrench = rng.normal(size=(600_000, 6))
    ros_pose = np.column_stack([position, np.tile([0.0, 0.0, 0.0, 1.0], (60_000, 1))])
    topics_ = {"/lbr/state/pose": (POSE, list(zip(pose_ns.tolist(), many_like(
        pose_message(0, (0, 0, 0), (0, 0, 0, 1)), pose_ns, ros_pose), strict=True))),
        "/ft/wrench": (WRENCH, list(zip(wrench_ns.tolist(), many_like(
            wrench_message(0, (0, 0, 0), (0, 0, 0)), wrench_ns, wrench), strict=True)))}
    # MCAP, whose reader is the service's own (SQLite's is a query, in the tests above).
    for storage in ("mcap",):
        path = write_bag(tmp_path / storage, topics_, storage)
        arrays = read_bag(path)
        # The first pose precedes the first wrench sample: left out.
        assert len(arrays["t"]) == 59_999
        assert np.array_equal(arrays["position"], position[1:])
        # 0.7 of the way from the sample 0.3 ms before to the one 0.7 ms after.
        k = 10 * np.arange(1, 60_000)
        want = wrench[k - 1] + (wrench[k] - wrench[k - 1]) * 0.7
        np.testing.assert_allclose(np.column_stack([arrays["force"], arrays["torque"]]),
                                   want, rtol=1e-12, atol=1e-12)
        shutil.rmtree(path)


# -- a live session's feed makes the rows of the bag ------------------------------------


def fed(feed: RosFeed, messages, rng, chunk=40) -> tuple[np.ndarray, list[str]]:
    """Feed the messages in stamp order, in pieces of random size, each run of one kind
    as one call (as the labelling loop does)."""
    order = sorted((ns, kind, payload) for kind, items in messages.items()
                   for ns, payload in items)
    rows, refused, i = [], [], 0
    while i < len(order):
        piece = order[i:i + int(rng.integers(1, chunk))]
        i += len(piece)
        start = 0
        for end in range(1, len(piece) + 1):
            if end == len(piece) or piece[end][1] != piece[start][1]:
                made, why = feed.take(piece[start][1], [p for _, _, p in piece[start:end]])
                rows.append(made)
                refused += why
                start = end
    return np.concatenate(rows), refused


def as_rows(arrays) -> np.ndarray:
    return np.column_stack([arrays[k] for k in ("t", "position", "quaternion", "force",
                                                "torque")])


@pytest.mark.parametrize("pose_type", [POSE, TRANSFORM])
def test_a_live_feed_makes_bit_for_bit_the_rows_of_its_bag(recording, tmp_path, pose_type):
    messages = ros_messages(recording, wrench_hz=1000.0, pose_type=pose_type)
    bag = read_bag(recording_bag(tmp_path / "b", recording, pose_type=pose_type))
    rows, refused = fed(RosFeed(pose_type), messages, np.random.default_rng(3))
    assert refused == [] and len(rows) == len(bag["t"]) == len(recording.t)
    assert np.array_equal(rows[:, 0], np.arange(len(rows)))
    assert np.array_equal(rows[:, 1:], as_rows(bag))


def test_a_live_feed_refuses_what_a_bag_would_and_goes_on_after_a_restart(recording):
    messages = ros_messages(recording, wrench_hz=500.0)
    pose, wrench = messages["pose"], messages["wrench"]
    feed = RosFeed(POSE)
    rows, why = feed.take("pose", [p for _, p in pose[:6]])  # before any wrench: wait
    assert len(rows) == 0 and why == [] and feed.waiting == 6
    rows, why = feed.take("wrench", [p for _, p in wrench[1:30]])
    assert why == ["pose stamped before the first wrench sample"]
    assert rows[:, 0].tolist() == [0, 1, 2, 3, 4]
    rows, why = feed.take("pose", [p for _, p in pose[6:8]] + [pose[3][1]])
    assert why == [f"pose stamped {rm.stamp_text(pose[3][0])}, not after the last pose taken"]
    assert len(rows) == 0  # poses 6 and 7 wait for the wrench
    rows, why = feed.take("wrench", [wrench[10][1], wrench_message(wrench[40][0], (0, 0, 0),
                                                                   (0, 0, 0), "tool0")])
    assert why == ["wrench message in frame 'tool0', not the session's 'ft_sensor'",
                   f"wrench stamped {rm.stamp_text(wrench[10][0])}, not after the last wrench"]
    rows, why = feed.take("pose", [b"\x00\x01\x00\x00"])
    assert why == ["pose message: 4 bytes: too short for a stamped message"]
    # Rebuilt from stored rows: seq and time go on after the last stored one.
    again = RosFeed(POSE, next_seq=50, after_t=pose[6][0] / 1e9)
    again.take("wrench", [p for _, p in wrench])
    rows, why = again.take("pose", [p for _, p in pose[5:9]])
    assert len(why) == 2 and rows[:, 0].tolist() == [50, 51]
    assert rows[0, 1] == rm.stamps_s(np.array([pose[7][0]]))[0]


@pytest.mark.parametrize("first", ["wrench", "pose"])
def test_either_stream_may_run_ahead_of_the_other(recording, first):
    """A replay sends as fast as it can, and one key's messages may come seconds before
    the other's: the rows are those of the bag all the same."""
    messages = ros_messages(recording, wrench_hz=1000.0)
    feed = RosFeed(POSE)
    second = "pose" if first == "wrench" else "wrench"
    rows, refused = [], []
    for kind in (first, second):
        for lo in range(0, len(messages[kind]), 500):
            made, why = feed.take(kind, [p for _, p in messages[kind][lo:lo + 500]])
            rows.append(made)
            refused += why
    rows = np.concatenate(rows)
    assert refused == [] and len(rows) == len(recording.t)
    full, _ = fed(RosFeed(POSE), messages, np.random.default_rng(4))
    assert np.array_equal(rows, full)


def chunk_at(data: bytes) -> int:
    """Where the first chunk record's body starts in an MCAP file."""
    at = 8
    while True:
        opcode, length = struct.unpack_from("<BQ", data, at)
        if opcode == 0x06:
            return at + 9
        at += 9 + length


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_hostile_mcap_upload_is_refused_before_it_is_decompressed(tmp_path, compression):
    """An upload is a file someone sent: a chunk that decompresses to more than it
    says, or says more than a bag may hold, a record past the end, are refused."""
    stamps = short_stream(5)
    big = wrench_message(START, (0, 0, 0), (0, 0, 0), frame_id="x" * 20_000_000)
    path = write_mcap(tmp_path / "bomb.mcap", {"/p": (POSE, pose_messages(stamps)),
                                               "/w": (WRENCH, [(START, big)])},
                      compression=compression)
    data = bytearray(path.read_bytes())
    assert len(data) < 1_000_000  # 20 MB of frame id, compressed
    at = chunk_at(data)
    said = bytearray(data)
    struct.pack_into("<Q", said, at + 16, 1000)  # the chunk says it holds 1000 bytes
    with pytest.raises(UploadError) as e:
        parse_mcap(bytes(said), META)
    assert e.value.field == "body" and "a chunk of 1001 bytes says it holds 1000" in str(e.value)
    struct.pack_into("<Q", said, at + 16, 1 << 40)
    with pytest.raises(UploadError) as e:
        parse_mcap(bytes(said), META)
    assert "more records once decompressed than a bag of its size holds" in str(e.value)
    with pytest.raises(UploadError) as e:
        parse_mcap(bytes(data[:at + 100]), META)
    assert e.value.field == "body" and "runs past the end" in str(e.value)
    other = bytearray(data)
    struct.pack_into("<Q", other, at - 8, 1 << 62)  # the chunk record's own length
    with pytest.raises(UploadError) as e:
        parse_mcap(bytes(other), META)
    assert e.value.field == "body" and "runs past the end" in str(e.value)


def test_damaged_and_strange_mcap_files_are_refused_naming_the_body(bags, tmp_path,
                                                                   monkeypatch):
    """What zstandard, lz4, mcap or a truncation raise is the body's problem (422), and a
    chunk may hold schemas, channels and messages only, a bag a bounded number."""
    good = (bags["mcap"] / "mcap.mcap").read_bytes()
    at = chunk_at(good)
    for data in (good[:8], good[:9], good[:at + 40]):
        with pytest.raises(UploadError) as e:
            parse_mcap(data, META)
        assert e.value.field == "body", data[:20]
    messages = ros_messages(synthetic.extraction(11, seed=3, duration_s=5.0))
    for compression in ("zstd", "lz4"):
        path = write_mcap(tmp_path / f"{compression}.mcap", {
            "/p": (POSE, messages["pose"]), "/w": (WRENCH, messages["wrench"])},
            compression=compression)
        data = bytearray(path.read_bytes())
        # The chunk's times, sizes, crc and compression name, then its compressed data,
        # whose first bytes are the frame's magic.
        start = chunk_at(data) + 8 + 8 + 8 + 4 + 4 + len(compression) + 8
        data[start] ^= 0xFF
        with pytest.raises(UploadError) as e:
            parse_mcap(bytes(data), META)
        assert e.value.field == "body" and "not a readable MCAP file" in e.value.detail
    plain = write_mcap(tmp_path / "plain.mcap", {"/p": (POSE, messages["pose"]), "/w": (
        WRENCH, messages["wrench"])}, compression="none")
    data = bytearray(plain.read_bytes())
    records = chunk_at(data) + 8 + 8 + 8 + 4 + 4 + 0 + 8  # no compression name
    data[records] = 0x00  # its first record now has opcode 0
    with pytest.raises(UploadError) as e:
        parse_mcap(bytes(data), META)
    assert "a chunk holds a record of opcode 0x00" in e.value.detail
    monkeypatch.setattr(_mcap, "MAX_MESSAGES", 100)
    with pytest.raises(UploadError) as e:
        parse_mcap(plain.read_bytes(), META)
    assert "more than 100 messages" in e.value.detail


def test_empty_and_oversized_messages_are_refused_each_with_its_reason():
    good = wrench_message(START, (1, 2, 3), (4, 5, 6))
    huge = wrench_message(START + 1, (1, 2, 3), (4, 5, 6), frame_id="f" * 2_000_000)
    stream = rm.decode([b"", good, b"", huge], WRENCH)
    assert stream.index.tolist() == [1]
    assert stream.problems == [
        (0, "0 bytes: too short for a stamped message"),
        (2, "0 bytes: too short for a stamped message"),
        (3, f"{len(huge)} bytes: more than any {WRENCH} of a rig (4096 at most)")]
    assert rm.decode([b"", b""], POSE).problems == [
        (0, "0 bytes: too short for a stamped message"),
        (1, "0 bytes: too short for a stamped message")]


def test_a_wrench_before_any_pose_sets_the_frame_the_poses_are_held_to(recording):
    messages = ros_messages(recording, wrench_hz=500.0, frame_id="base_link")
    pose = ros_messages(recording, wrench_hz=500.0)["pose"]  # in ft_sensor
    feed = RosFeed(POSE)
    rows, why = feed.take("wrench", [p for _, p in messages["wrench"][:20]])
    assert len(rows) == 0 and why == [] and feed.frame_id == "base_link"
    rows, why = feed.take("pose", [p for _, p in pose[:3]])
    assert len(rows) == 0
    assert why == ["pose message in frame 'ft_sensor', not the session's 'base_link'"] * 3
