"""rosbag2 recordings for the tests, written by rosbags (MCAP and SQLite storage)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from service.tools.rig import ros_messages

STORE = get_typestore(Stores.ROS2_HUMBLE)
TYPES = STORE.types
POSE = "geometry_msgs/msg/PoseStamped"
TRANSFORM = "geometry_msgs/msg/TransformStamped"
WRENCH = "geometry_msgs/msg/WrenchStamped"
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


def write_bag(path: Path, topics: dict[str, tuple[str, list[tuple[int, bytes]]]],
              storage: str = "mcap") -> Path:
    """A bag folder at ``path``: ``{topic: (msgtype, [(stamp_ns, cdr), ...])}``, each
    topic's messages in the order given, logged at their stamps (a message stamped
    before the one before it is logged with that one: its header stamp is out of
    order)."""
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        connections = {topic: writer.add_connection(topic, msgtype, typestore=STORE)
                       for topic, (msgtype, _) in topics.items()}
        order = []
        for topic, (_, items) in topics.items():
            logged = np.maximum.accumulate([ns for ns, _ in items]) if items else []
            order += [(int(ns), topic, k) for k, ns in enumerate(logged)]
        for ns, topic, k in sorted(order):
            writer.write(connections[topic], ns, topics[topic][1][k][1])
    return path


def recording_bag(path: Path, recording, storage: str = "mcap", *, wrench_hz: float = 1000.0,
                  pose_type: str = POSE, frame_id: str = "ft_sensor") -> Path:
    """A recording as a rig on ROS 2 records it: ``/lbr/state/pose`` and ``/ft/wrench``
    (`service.tools.rig.ros_messages`)."""
    messages = ros_messages(recording, wrench_hz=wrench_hz, pose_type=pose_type,
                            frame_id=frame_id)
    return write_bag(path, {"/lbr/state/pose": (pose_type, messages["pose"]),
                            "/ft/wrench": (WRENCH, messages["wrench"])}, storage)


def stamp(ns: int):
    return TYPES["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns: int, frame_id: str = "ft_sensor"):
    return TYPES["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame_id)


def vector(kind: str, xyz):
    return TYPES[f"geometry_msgs/msg/{kind}"](x=float(xyz[0]), y=float(xyz[1]),
                                              z=float(xyz[2]))


def pose_message(ns: int, position, xyzw, frame_id: str = "ft_sensor",
                 little_endian: bool = True) -> bytes:
    q = TYPES["geometry_msgs/msg/Quaternion"](x=float(xyzw[0]), y=float(xyzw[1]),
                                              z=float(xyzw[2]), w=float(xyzw[3]))
    message = TYPES[POSE](header=header(ns, frame_id), pose=TYPES["geometry_msgs/msg/Pose"](
        position=vector("Point", position), orientation=q))
    return bytes(STORE.serialize_cdr(message, POSE, little_endian=little_endian))


def wrench_message(ns: int, force, torque, frame_id: str = "ft_sensor",
                   little_endian: bool = True) -> bytes:
    message = TYPES[WRENCH](header=header(ns, frame_id), wrench=TYPES[
        "geometry_msgs/msg/Wrench"](force=vector("Vector3", force),
                                    torque=vector("Vector3", torque)))
    return bytes(STORE.serialize_cdr(message, WRENCH, little_endian=little_endian))


def many_like(template: bytes, stamps_ns: np.ndarray, values: np.ndarray) -> list[bytes]:
    """Copies of one little-endian message that differ in their stamps and in the
    float64 values that end it: long streams without a serialiser call per message."""
    rows = np.tile(np.frombuffer(template, np.uint8), (len(stamps_ns), 1))
    rows[:, 4:8] = (stamps_ns // 10**9).astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, 8:12] = (stamps_ns % 10**9).astype("<u4").view(np.uint8).reshape(-1, 4)
    width = 8 * values.shape[1]
    rows[:, len(template) - width:] = values.astype("<f8").view(np.uint8).reshape(-1, width)
    return [row.tobytes() for row in rows]


def write_mcap(path: Path, topics: dict[str, tuple[str, list[tuple[int, bytes]]]], *,
               chunked: bool = True, compression: str = "zstd") -> Path:
    """An ``.mcap`` file written by the mcap library as ROS 2 writes one (``ros2msg``
    schemas, ``cdr`` messages), in chunks compressed with ``compression`` ("zstd",
    "lz4" or "none") or, ``chunked=False``, with every record in the data section."""
    from mcap.writer import CompressionType, Writer

    with path.open("wb") as f:
        writer = Writer(f, compression=CompressionType[compression.upper()],
                        use_chunking=chunked)
        writer.start(profile="ros2", library="tests")
        channels = {}
        for topic, (msgtype, _) in topics.items():
            definition, _ = STORE.generate_msgdef(msgtype)
            schema = writer.register_schema(msgtype, "ros2msg", definition.encode())
            channels[topic] = writer.register_channel(topic, "cdr", schema)
        order = sorted((ns, topic, k) for topic, (_, items) in topics.items()
                       for k, (ns, _) in enumerate(items))
        for ns, topic, k in order:
            writer.add_message(channels[topic], log_time=ns, data=topics[topic][1][k][1],
                               publish_time=ns)
        writer.finish()
    return path
