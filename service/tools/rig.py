"""A training rig in software: streams recordings into live sessions over Zenoh.

`Rig` is the rig side of the live protocol (docs/live.md) with nothing but
eclipse-zenoh in client mode and the service's wire format (`service.live.wire`): what
the tests and benchmarks use to drive the service from another process, independently
of the client SDK. `rows_of` gives a recording's ``mdssb.sample.v1`` rows and `paced`
the timing of a rig that sends each message once its last sample is measured.

A rig on ROS 2 is played too (docs/ros2.md): `ros_messages` gives a recording's pose
and wrench as the CDR messages ROS 2 serialises (written by rosbags, not by the
service's reader), and `Rig.stream_ros` puts each one on its topic's Zenoh key, one
put per message, as Zenoh's ROS 2 bridge does.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time

import numpy as np
import zenoh

from mdssb import SAMPLE_ARRAYS
from service.ingest.ros_messages import POSE_TYPES
from service.live.sealing import Seal, SealError, session_seals
from service.live.transport import zenoh_config
from service.live.wire import encode_rows, session_key


def rows_of(recording, first_seq: int = 0) -> np.ndarray:
    """The ``mdssb.sample.v1`` rows of a recording, ``seq`` numbered from ``first_seq``.

    Parameters
    ----------
    recording
        Anything with ``t``, ``position``, ``quaternion``, ``force`` and ``torque``.
    first_seq : int
        The ``seq`` of the first row.

    Returns
    -------
    ndarray, shape (T, 15)
        ``seq, t, px, py, pz, qw, qx, qy, qz, fx, fy, fz, tx, ty, tz``.
    """
    n = len(recording.t)
    seq = np.arange(first_seq, first_seq + n, dtype=np.float64)
    return np.column_stack([seq, *(getattr(recording, name) for name in SAMPLE_ARRAYS)])


def paced(t, batch: int, speed: float):
    """``(lo, hi)`` of each batch of samples, each once its last sample is due.

    A rig sends a message once its last sample has been measured: at ``speed`` x real
    time from the first sample (0: no waiting).
    """
    t = np.asarray(t, dtype=np.float64)
    started = time.monotonic()
    for lo in range(0, len(t), batch):
        hi = min(lo + batch, len(t))
        if speed > 0:
            time.sleep(max(0.0, started + (t[hi - 1] - t[0]) / speed - time.monotonic()))
        yield lo, hi


def ros_messages(recording, *, wrench_hz: float = 1000.0, frame_id: str = "ft_sensor",
                 pose_type: str = POSE_TYPES[0], start_ns: int = 1_700_000_000 * 10**9
                 ) -> dict[str, list[tuple[int, bytes]]]:
    """A recording as a ROS 2 rig publishes it: ``{"pose": [(stamp_ns, cdr), ...],
    "wrench": [...]}``.

    The pose comes at the recording's times, the wrench at ``wrench_hz`` from the first
    pose to the first sample at or after the last one (interpolated from the
    recording's, held at its last value past its end), both stamped ``start_ns`` plus the time
    from the recording's first sample, in ``frame_id``; ``pose_type`` is PoseStamped or
    TransformStamped (its child frame ``forceps``).
    """
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    t = np.asarray(recording.t, dtype=np.float64) - float(recording.t[0])
    pose_ns = start_ns + np.round(t * 1e9).astype(np.int64)
    step_ns = int(round(1e9 / wrench_hz))
    # To the first sample at or after the last pose: every pose has a wrench after it.
    wrench_ns = np.arange(pose_ns[0], pose_ns[-1] + step_ns, step_ns, dtype=np.int64)
    at = (wrench_ns - start_ns) / 1e9
    wrench = np.column_stack([np.interp(at, t, column) for column in np.column_stack(
        [recording.force, recording.torque]).T])

    def header(ns: int):
        stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def vector(kind: str, xyz):
        return types[f"geometry_msgs/msg/{kind}"](x=float(xyz[0]), y=float(xyz[1]),
                                                   z=float(xyz[2]))

    def quaternion(wxyz):
        return types["geometry_msgs/msg/Quaternion"](x=float(wxyz[1]), y=float(wxyz[2]),
                                                     z=float(wxyz[3]), w=float(wxyz[0]))

    poses = []
    for ns, p, q in zip(pose_ns.tolist(), recording.position, recording.quaternion,
                        strict=True):
        if pose_type == POSE_TYPES[0]:
            message = types[pose_type](header=header(ns), pose=types["geometry_msgs/msg/Pose"](
                position=vector("Point", p), orientation=quaternion(q)))
        else:
            message = types[pose_type](
                header=header(ns), child_frame_id="forceps",
                transform=types["geometry_msgs/msg/Transform"](
                    translation=vector("Vector3", p), rotation=quaternion(q)))
        poses.append((ns, bytes(store.serialize_cdr(message, pose_type))))
    wrenches = []
    kind = "geometry_msgs/msg/WrenchStamped"
    for ns, w in zip(wrench_ns.tolist(), wrench, strict=True):
        message = types[kind](header=header(ns), wrench=types["geometry_msgs/msg/Wrench"](
            force=vector("Vector3", w[:3]), torque=vector("Vector3", w[3:])))
        wrenches.append((ns, bytes(store.serialize_cdr(message, kind))))
    return {"pose": poses, "wrench": wrenches}


class Rig:
    """One Zenoh client session streaming one or more live sessions.

    Parameters
    ----------
    endpoint : str
        Where the service listens, e.g. ``tcp/127.0.0.1:7447`` (the ``endpoints`` of
        ``POST /v1/sessions``).
    """

    def __init__(self, endpoint: str):
        # Client mode, the one endpoint, no scouting: a rig talks to the service it was
        # told about and nothing else on the network.
        self.session = zenoh.open(zenoh_config("client", [], [endpoint]))
        self._lock = threading.Lock()
        #: Every message received, by key, with the wall time it arrived.
        self.received: dict[str, list[tuple[float, bytes]]] = {}
        self._subscribers = []
        self._publishers = {}
        self._digests: dict[str, bytes] = {}  # SHA-256 of the token of a sealed session
        self._sealers: dict[str, Seal] = {}

    def seal(self, session_id: str, token: str) -> None:
        """Seal what is sent to the session, and open what comes from it, with its token
        (a service with tokens: the session's ``sealing`` is mdssb.sealed.v1)."""
        self._digests[session_id] = hashlib.sha256(token.encode()).digest()
        self._sealers[session_id] = session_seals(session_id,
                                                  self._digests[session_id])["samples"]

    def listen(self, session_id: str) -> None:
        """Collect the session's labels and feedback, with the time each arrived."""
        for channel in ("labels", "feedback"):
            key = session_key(session_id, channel)
            self.received.setdefault(key, [])
            self._subscribers.append(self.session.declare_subscriber(key, self._collect))

    def _collect(self, sample) -> None:
        # Only store here: a Zenoh callback must not call back into Zenoh.
        arrived = time.time()
        with self._lock:
            self.received[str(sample.key_expr)].append((arrived, sample.payload.to_bytes()))

    def publisher(self, session_id: str):
        """The session's samples publisher, once the service's subscriber matches it
        (or after 10 s)."""
        key = session_key(session_id, "samples")
        if key not in self._publishers:
            # BLOCK: a sample waits for room on the link rather than being dropped.
            publisher = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 10
            while not publisher.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            self._publishers[key] = publisher
        return self._publishers[key]

    def drop(self, session_id: str) -> None:
        """Undeclare the session's publisher and forget its seal (a rig that streams
        session after session keeps only those it streams)."""
        publisher = self._publishers.pop(session_key(session_id, "samples"), None)
        if publisher is not None:
            publisher.undeclare()
        self._sealers.pop(session_id, None)
        self._digests.pop(session_id, None)

    def send(self, session_id: str, payload: bytes) -> None:
        """Put one payload on the session's samples key, sealed if `seal` was called."""
        sealer = self._sealers.get(session_id)
        self.publisher(session_id).put(sealer.seal(payload) if sealer else payload)

    def stream(self, session_id: str, rows: np.ndarray, batch: int = 5,
               speed: float = 1.0) -> list[float]:
        """Send rows in batches, paced at ``speed`` x real time (0: no pacing).

        Returns the wall time each batch was sent, one entry per row (its batch's).
        """
        sent = np.zeros(len(rows))
        for lo, hi in paced(rows[:, 1], batch, speed):
            self.send(session_id, encode_rows(rows[lo:hi]))
            sent[lo:hi] = time.time()
        return sent.tolist()

    def stream_ros(self, keys: dict[str, str], messages: dict[str, list[tuple[int, bytes]]],
                   speed: float = 1.0) -> dict[str, list[float]]:
        """Put ROS 2 messages on their keys (``{"pose": key, "wrench": key}``) in the order
        of their stamps, one put each, paced at ``speed`` x real time (0: no pacing).

        Returns the wall time each message was sent, by kind.
        """
        publishers = {kind: self.session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK)
            for kind, key in keys.items()}
        deadline = time.monotonic() + 10
        while (not all(p.matching_status.matching for p in publishers.values())
               and time.monotonic() < deadline):
            time.sleep(0.01)
        order = sorted((ns, kind, k) for kind, items in messages.items()
                       for k, (ns, _) in enumerate(items))
        sent = {kind: [0.0] * len(items) for kind, items in messages.items()}
        first = order[0][0] if order else 0
        started = time.monotonic()
        for ns, kind, k in order:
            if speed > 0:
                time.sleep(max(0.0, started + (ns - first) / 1e9 / speed - time.monotonic()))
            publishers[kind].put(messages[kind][k][1])
            sent[kind][k] = time.time()
        for publisher in publishers.values():
            publisher.undeclare()
        return sent

    def events(self, session_id: str, channel: str = "labels") -> list[tuple[float, dict]]:
        """Events received so far on ``channel`` (labels or feedback), flattened, each
        with its arrival time; of a sealed session, those whose seal verifies."""
        with self._lock:
            messages = list(self.received.get(session_key(session_id, channel), []))
        # A fresh key each call: every message is opened again, in order.
        digest = self._digests.get(session_id)
        seal = Seal(session_key(session_id, channel), digest) if digest else None
        out = []
        for arrived, payload in messages:
            if seal is not None:
                try:
                    payload = seal.open(payload)
                except SealError:
                    continue
            value = json.loads(payload)
            out.extend((arrived, e) for e in (value if isinstance(value, list) else [value]))
        return out

    def wait_for(self, session_id: str, event_type: str, timeout: float = 30.0) -> bool:
        """Whether a label event of ``event_type`` arrived within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(e["type"] == event_type for _, e in self.events(session_id)):
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        """Undeclare everything and close the Zenoh session."""
        for publisher in self._publishers.values():
            publisher.undeclare()
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self.session.close()
