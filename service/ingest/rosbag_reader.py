"""rosbag2 recordings as extractions: a pose topic and a wrench topic on one clock.

A bag is a folder with its ``metadata.yaml`` and MCAP or SQLite storage, or a single
``.mcap`` file; rosbags reads every form, with no ROS installation. From it one pose
topic (``geometry_msgs/msg/PoseStamped`` or ``TransformStamped``) and one wrench topic
(``geometry_msgs/msg/WrenchStamped``) are taken (`service.ingest.ros_messages`):

* Topics: named by ``pose_topic`` and ``wrench_topic``; when one is not named, the one
  topic of its kind in the bag (several: name one).
* Time: the header stamps, ``t = sec + nanosec / 1e9``, not the bag's receive times.
  Stamps must increase within each topic (out of order, or repeated: refused) and
  leave no gap (`ros_messages.GAP_S`, `GAP_STEPS`).
* One clock: every pose stamp gets the wrench interpolated at it
  (`ros_messages.wrench_at`); the poses before the first wrench sample or after the
  last are left out, and two streams that do not overlap are refused.
* Frames: a recording holds pose and wrench in one frame, the sensor's (docs/data.md).
  Each topic must keep one ``header.frame_id``; ``frame_id``, when given, is the one
  both must carry; when not, the wrench must carry the pose's.
* Units: ROS uses metres and newtons (REP 103); a position beyond `MAX_POSITION_M`
  from the frame's origin or a force beyond `MAX_FORCE_N` is taken for another unit
  and refused. Quaternions follow the rules of every upload (`service.ingest.rules`).

Each problem is an `UploadError` naming the option at fault (``pose_topic``,
``wrench_topic``, ``frame_id``) or ``body``, with the topic and message in the detail.

Reading: an MCAP bag (a folder of ``.mcap`` files, or one) is read record by record
(`service.ingest._mcap`: rosbags' own MCAP reader spends about 4 µs a message, 2.7 s
for ten minutes with a 1 kHz wrench); an uploaded file is read from memory, and
checked as what it is, a file someone sent. Every other bag (SQLite storage, or MCAP
files compressed whole) is read with rosbags.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

from service.ingest import _mcap, ros_messages
from service.ingest.errors import Problems, UploadError
from service.ingest.ros_messages import POSE_TYPES, WRENCH_TYPES, Stream
from service.ingest.rules import Upload, finish_upload, metadata_fields

#: The options of a bag's import, beside the metadata (query parameters, CSV columns).
ROS_OPTIONS = ("pose_topic", "wrench_topic", "frame_id")
#: Farther from the frame's origin than any rig reaches: a millimetre reading, rather.
MAX_POSITION_M = 10.0
#: More than any extraction pulls (a few hundred newtons): millinewtons, rather.
MAX_FORCE_N = 5_000.0
_KINDS = {"pose_topic": ("a pose", POSE_TYPES), "wrench_topic": ("a wrench", WRENCH_TYPES)}


@dataclass(frozen=True)
class Topic:
    """One topic of a bag: its name, message type and number of messages."""

    name: str
    msgtype: str
    count: int

    def __str__(self) -> str:
        return f"{self.name} ({self.msgtype}, {self.count} messages)"


def _open(path: Path) -> Reader:
    try:
        reader = Reader(path)
        reader.open()
    except Exception as e:  # whatever a damaged bag makes rosbags raise (TypeError, too)
        raise UploadError("body", f"{path.name}: not a rosbag2 recording ({e})") from None
    return reader


def topics(path: str | os.PathLike) -> list[Topic]:
    """The topics of the bag at ``path`` (a folder with ``metadata.yaml``, or an
    ``.mcap`` file), with their types and message counts.

    Raises
    ------
    UploadError
        ``body``: ``path`` is not a bag that can be read.
    """
    path = Path(path)
    files = _mcap_files(path)
    if files:
        return _mcap_topics(_read_mcap([f.read_bytes() for f in files], path.name))
    reader = _open(path)
    try:
        return _topics(reader)
    finally:
        reader.close()


def _read_mcap(files: list[bytes], name: str) -> _mcap.Content:
    try:
        return _mcap.read(files, keep=(*POSE_TYPES, *WRENCH_TYPES))
    except Exception as e:  # what mcap, zstandard and lz4 raise on a bad file is theirs
        raise UploadError("body", f"{name}: not a readable MCAP file ({e})") from None


def _mcap_topics(content: _mcap.Content) -> list[Topic]:
    return [Topic(name, content.types[name], content.counts[name])
            for name in sorted(content.types)]


def _topics(reader: Reader) -> list[Topic]:
    counts: dict[tuple[str, str], int] = {}
    for c in reader.connections:
        counts[c.topic, c.msgtype] = counts.get((c.topic, c.msgtype), 0) + c.msgcount
    return [Topic(name, msgtype, n) for (name, msgtype), n in sorted(counts.items())]


def _choose(option: str, named: str | None, found: list[Topic]) -> Topic:
    """The topic for ``option``: the one named, or the one of its kind in the bag."""
    what, types = _KINDS[option]
    listing = "; the bag's topics: " + ", ".join(map(str, found))
    if named is None:
        fitting = [t for t in found if t.msgtype in types and t.count]
        if len(fitting) != 1:
            problem = "several topics carry" if fitting else "no topic carries"
            raise UploadError(option, f"{problem} {what} ({' or '.join(types)}): name the "
                                      f"one to read{listing}")
        return fitting[0]
    same = [t for t in found if t.name == named]
    if not same:
        raise UploadError(option, f"no topic {named!r} in the bag{listing}")
    if same[0].msgtype not in types:
        raise UploadError(option, f"{named} carries {same[0].msgtype}, not {what} "
                                  f"({' or '.join(types)})")
    if not same[0].count:
        raise UploadError(option, f"no message on {named}")
    return same[0]


def read_bag(path: str | os.PathLike, pose_topic: str | None = None,
             wrench_topic: str | None = None, frame_id: str | None = None
             ) -> dict[str, np.ndarray]:
    """The sample arrays of a bag: its pose with the wrench on the pose's clock.

    Parameters
    ----------
    path : path-like
        A bag folder (``metadata.yaml`` with MCAP or SQLite storage) or an ``.mcap``
        file.
    pose_topic, wrench_topic : str, optional
        The topics to read; by default the one pose topic and the one wrench topic.
    frame_id : str, optional
        The frame both topics must be given in; by default the pose's.

    Returns
    -------
    dict
        ``t`` (T,), ``position`` (T, 3), ``quaternion`` (T, 4, ``w`` first), ``force``
        (T, 3), ``torque`` (T, 3), not yet through the checks of every upload.

    Raises
    ------
    UploadError
        Every problem found, each naming ``body``, ``pose_topic``, ``wrench_topic`` or
        ``frame_id`` (see the module's notes).
    """
    path = Path(path)
    files = _mcap_files(path)
    if files:
        content = _read_mcap([f.read_bytes() for f in files], path.name)
        return _arrays(path.name, _mcap_topics(content), content.messages.get, pose_topic,
                       wrench_topic, frame_id)
    reader = _open(path)
    try:
        def fetch(topic: str) -> list:
            wanted = [c for c in reader.connections if c.topic == topic]
            try:
                return [data for _, _, data in reader.messages(connections=wanted)]
            except Exception as e:  # what rosbags raises on a damaged bag is its own
                raise UploadError("body", f"{path.name}: a message of {topic} cannot be "
                                          f"read ({e})") from None

        return _arrays(path.name, _topics(reader), fetch, pose_topic, wrench_topic,
                       frame_id)
    finally:
        reader.close()


def _arrays(name: str, found: list[Topic], fetch: Callable[[str], list], pose_topic,
            wrench_topic, frame_id) -> dict[str, np.ndarray]:
    """`read_bag` of a bag whose topics are ``found``, ``fetch(topic)`` giving the data
    of a topic's messages."""
    if not any(t.count for t in found):
        raise UploadError("body", f"{name}: the bag holds no messages")
    problems = Problems()
    chosen = {option: problems.check(_choose, option, named, found)
              for option, named in (("pose_topic", pose_topic),
                                    ("wrench_topic", wrench_topic))}
    problems.raise_found()
    streams = {option: ros_messages.decode(fetch(topic.name), topic.msgtype)
               for option, topic in chosen.items()}
    return aligned(streams["pose_topic"], streams["wrench_topic"], frame_id,
                   {option: topic.name for option, topic in chosen.items()})


def _mcap_files(path: Path) -> list[Path]:
    """The MCAP files of a bag in the order recorded (a split bag's ``name_0.mcap``,
    ``name_1.mcap``, ..., ``name_10.mcap``); none for SQLite storage or files
    compressed whole (rosbags reads those)."""
    if path.is_file():
        return [path] if path.suffix.lower() == ".mcap" else []
    if not path.is_dir() or any(path.glob("*.db3")):
        return []
    return sorted(path.glob("*.mcap"), key=lambda p: [
        int(part) if part.isdigit() else part for part in re.split(r"(\d+)", p.name)])


def aligned(pose: Stream, wrench: Stream, frame_id: str | None,
            names: dict[str, str]) -> dict[str, np.ndarray]:
    """The arrays of two whole streams, checked (see `read_bag`); ``names`` says what
    each stream is called in messages (its topic)."""
    problems = Problems()
    for option, stream in (("pose_topic", pose), ("wrench_topic", wrench)):
        problems.check(_whole, option, names[option], stream)
    problems.raise_found()
    problems.check(_frames, pose, wrench, frame_id, names)
    inside, values = ros_messages.wrench_at(pose.stamp_ns, wrench.stamp_ns, wrench.values)
    if not inside.any():
        span = {k: ros_messages.stamps_s(s.stamp_ns[[0, -1]]) for k, s in (("pose", pose),
                                                                          ("wrench", wrench))}
        problems.add("wrench_topic", (
            f"{names['wrench_topic']} ({span['wrench'][0]:.3f} to {span['wrench'][1]:.3f} s) "
            f"and {names['pose_topic']} ({span['pose'][0]:.3f} to {span['pose'][1]:.3f} s) do "
            "not overlap in time: are both stamped with one clock?"))
    problems.check(_units, pose.values, values, names)
    problems.raise_found()
    at = pose.values[inside]
    return {"t": ros_messages.stamps_s(pose.stamp_ns[inside]), "position": at[:, :3],
            "quaternion": at[:, 3:], "force": values[:, :3], "torque": values[:, 3:]}


def _whole(option: str, topic: str, stream: Stream) -> None:
    """Refuse a stream with an unreadable message, stamps out of order or a gap."""
    if stream.problems:
        index, why = stream.problems[0]
        more = len(stream.problems) - 1
        raise UploadError(option, f"message {index} on {topic}: {why}"
                                  + (f" (and {more} more)" if more else ""))
    if not len(stream):
        raise UploadError(option, f"no message on {topic}")
    stamps, text = stream.stamp_ns, ros_messages.stamp_text
    k = ros_messages.first_disorder(stamps)
    if k is not None:
        raise UploadError(option, (
            f"message {stream.index[k]} on {topic} is stamped {text(stamps[k])}, not after "
            f"the one before it ({text(stamps[k - 1])}): stamps must increase"))
    k = ros_messages.first_gap(stamps)
    if k is not None:
        raise UploadError(option, (
            f"no message on {topic} for {(stamps[k] - stamps[k - 1]) / 1e9:.3f} s after "
            f"{text(stamps[k - 1])} (message {stream.index[k]}): a gap in the recording"))


def _frames(pose: Stream, wrench: Stream, frame_id: str | None,
            names: dict[str, str]) -> None:
    problems = Problems()
    for option, stream in (("pose_topic", pose), ("wrench_topic", wrench)):
        if len(stream.frame_ids) > 1:
            k = int(np.argmax(stream.frame_of != 0))
            problems.add(option, (
                f"message {stream.index[k]} on {names[option]} is in frame "
                f"{stream.frame_ids[stream.frame_of[k]]!r}, the ones before it in "
                f"{stream.frame_ids[0]!r}: a recording keeps one frame"))
    problems.raise_found()
    expected = pose.frame_ids[0] if frame_id is None else frame_id
    for option, stream in (("pose_topic", pose), ("wrench_topic", wrench)):
        if stream.frame_ids[0] != expected:
            whose = (f"frame_id {frame_id!r}" if frame_id is not None
                     else f"the poses' frame {expected!r}")
            problems.add("frame_id" if frame_id is not None else option, (
                f"{names[option]} is in frame {stream.frame_ids[0]!r}, not {whose}: pose and "
                "wrench must both be given in the sensor frame (docs/ros2.md)"))
    problems.raise_found()


def _units(pose: np.ndarray, wrench: np.ndarray, names: dict[str, str]) -> None:
    problems = Problems()
    far = float(np.max(np.linalg.norm(pose[:, :3], axis=1), initial=0.0))
    if far > MAX_POSITION_M:
        problems.add("pose_topic", (
            f"positions on {names['pose_topic']} reach {far:.4g} m from the frame's origin: "
            "ROS positions are in metres (REP 103), not millimetres"))
    strong = float(np.max(np.linalg.norm(wrench[:, :3], axis=1), initial=0.0))
    if strong > MAX_FORCE_N:
        problems.add("wrench_topic", (
            f"forces on {names['wrench_topic']} reach {strong:.4g} N: ROS forces are in "
            "newtons (REP 103), not millinewtons"))
    problems.raise_found()


def _options(query: dict) -> dict:
    """The ROS options of ``query``: strings, ``None`` when not given or empty."""
    return {key: (query.get(key) or None) for key in ROS_OPTIONS}


def parse_bag(path: str | os.PathLike, query: dict) -> Upload:
    """A bag at ``path`` with its metadata and `ROS_OPTIONS` in ``query`` (the
    spellings of query parameters), as an `Upload`.

    Raises
    ------
    UploadError
        The metadata's problems and the bag's (`read_bag`), together.
    """
    problems = Problems()
    meta = problems.check(metadata_fields, {k: v for k, v in query.items()
                                            if k not in ROS_OPTIONS}, from_query=True)
    arrays = problems.check(read_bag, path, **_options(query))
    return finish_upload(problems, meta, arrays)


def parse_mcap(body: bytes, query: dict) -> Upload:
    """An ``.mcap`` file sent whole (``application/x-mcap``), with its metadata and
    `ROS_OPTIONS` in ``query``, as an `Upload`; see `parse_bag`."""
    problems = Problems()
    meta = problems.check(metadata_fields, {k: v for k, v in query.items()
                                            if k not in ROS_OPTIONS}, from_query=True)

    def read() -> dict[str, np.ndarray]:
        content = _read_mcap([body], "the body")
        return _arrays("the body", _mcap_topics(content), content.messages.get,
                       **_options(query))

    return finish_upload(problems, meta, problems.check(read))
