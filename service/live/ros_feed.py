"""A live session fed by ROS 2: pose and wrench messages in, ``mdssb.sample.v1`` rows out.

A rig on ROS 2 publishes the forceps' pose and the jaw's wrench on two topics, and
Zenoh's ROS 2 bridge puts each message, in CDR as it is, on the Zenoh key of its topic
(docs/ros2.md). `RosFeed` is the transport-independent part of such a session: it
decodes what came on the two keys (`service.ingest.ros_messages`), puts the two streams
on the pose's clock exactly as an imported bag is (`ros_messages.wrench_at`), and hands
the session's `SessionCore` the rows a rig sending samples would have sent.

Rules:

- A pose becomes a row once the wrench has been heard at or after its stamp, so the
  wrench on both sides of it is known; the row's ``seq`` counts the rows made, and its
  ``t`` is the pose's stamp in seconds, as in an imported bag.
- A pose stamped before the first wrench sample gets no row (an imported bag leaves it
  out too); nor does one stamped no later than the last pose taken (out of order, or
  repeated), nor a wrench sample no later than the last one: each is refused with its
  reason. Poses waiting for the wrench wait at most `MAX_WAITING` at a time, and the
  wrench is kept back to the last pose taken, at most `MAX_WRENCH` samples: either
  stream may run ahead of the other by a minute.
- Every message must be in the session's frame: ``frame_id`` when the session names
  one, else the frame of the first message read, pose or wrench (a bag is refused
  whole when its two topics differ; a session cannot wait for the whole, so it refuses
  what does not match what came first, and says so in every refusal). After a restart
  the first message read afterwards sets it again.
- After a restart or a takeover the feed goes on from the stored rows: ``seq`` after
  the last stored one, poses after its ``t``.
"""

from __future__ import annotations

import numpy as np

from service.ingest import ros_messages
from service.ingest.ros_messages import WRENCH_TYPES
from service.live.wire import ROW_WIDTH

#: Poses kept while the wrench has not passed them: 60 s at 100 Hz. Past it the oldest
#: are refused.
MAX_WAITING = 6_000
#: Wrench samples kept for poses that have not come yet: 60 s at 1 kHz (2.9 MB). Past
#: it the oldest are dropped, and a pose older than what is kept is refused.
MAX_WRENCH = 60_000
#: The two streams a ROS-fed session takes, by the name the session's keys give them.
KINDS = ("pose", "wrench")


class RosFeed:
    """The pose and wrench streams of one live session, turned into sample rows.

    Not thread-safe by itself: the session's lock is held around every call.

    Parameters
    ----------
    pose_type : str
        ``geometry_msgs/msg/PoseStamped`` or ``geometry_msgs/msg/TransformStamped``.
    frame_id : str, optional
        The frame every message must be in; by default the first message's.
    next_seq : int
        The ``seq`` of the next row made.
    after_t : float
        Poses stamped at or before this time (seconds) are refused: the stored ones.
    """

    def __init__(self, pose_type: str, frame_id: str | None = None, next_seq: int = 0,
                 after_t: float = -np.inf):
        self.pose_type = pose_type
        self.frame_id = frame_id
        self.next_seq = next_seq
        self.after_t = after_t
        self._last_pose_ns: int | None = None
        self._poses = np.zeros((0, 7))
        self._pose_ns = np.zeros(0, np.int64)
        #: The wrench samples still needed: the last one before the oldest waiting pose,
        #: and every later one.
        self._wrench = np.zeros((0, 6))
        self._wrench_ns = np.zeros(0, np.int64)

    @property
    def waiting(self) -> int:
        """Poses that wait for the wrench to pass them."""
        return len(self._pose_ns)

    def take(self, kind: str, payloads: list[bytes]) -> tuple[np.ndarray, list[str]]:
        """The rows that the messages of one kind, in the order they came, complete.

        Returns
        -------
        rows : ndarray, shape (n, 15)
            ``mdssb.sample.v1`` rows, ``seq`` continuing the last one made.
        refused : list of str
            Why each message that was not used was refused, one reason each.
        """
        msgtype = self.pose_type if kind == "pose" else WRENCH_TYPES[0]
        stream = ros_messages.decode(payloads, msgtype)
        refused = [f"{kind} message: {why}" for _, why in stream.problems]
        keep = self._in_frame(stream, kind, refused)
        stamp_ns, values = stream.stamp_ns[keep], stream.values[keep]
        if kind == "pose":
            self._add_poses(stamp_ns, values, refused)
        else:
            self._add_wrench(stamp_ns, values, refused)
        return self._ready(refused), refused

    def _in_frame(self, stream, kind: str, refused: list[str]) -> np.ndarray:
        """Which messages are in the session's frame (if not named, the first message's)."""
        if not len(stream):
            return np.zeros(0, bool)
        if self.frame_id is None:
            self.frame_id = stream.frame_ids[stream.frame_of[0]]
        names = np.array(stream.frame_ids, dtype=object)[stream.frame_of]
        keep = names == self.frame_id
        refused += [f"{kind} message in frame {name!r}, not the session's {self.frame_id!r}"
                    for name in names[~keep]]
        return keep

    def _add_poses(self, stamp_ns: np.ndarray, values: np.ndarray, refused: list) -> None:
        keep = _increasing(stamp_ns, self._last_pose_ns)
        keep &= ros_messages.stamps_s(stamp_ns) > self.after_t
        refused += [f"pose stamped {ros_messages.stamp_text(ns)}, not after the last pose "
                    "taken" for ns in stamp_ns[~keep]]
        if keep.any():
            self._last_pose_ns = int(stamp_ns[keep][-1])
        self._pose_ns = np.concatenate([self._pose_ns, stamp_ns[keep]])
        self._poses = np.concatenate([self._poses, values[keep]])
        over = len(self._pose_ns) - MAX_WAITING
        if over > 0:
            refused += [f"pose waited for the wrench longer than {MAX_WAITING} poses"] * over
            self._pose_ns, self._poses = self._pose_ns[over:], self._poses[over:]

    def _add_wrench(self, stamp_ns: np.ndarray, values: np.ndarray, refused: list) -> None:
        keep = _increasing(stamp_ns, int(self._wrench_ns[-1]) if len(self._wrench_ns)
                           else None)
        refused += [f"wrench stamped {ros_messages.stamp_text(ns)}, not after the last "
                    "wrench" for ns in stamp_ns[~keep]]
        self._wrench_ns = np.concatenate([self._wrench_ns, stamp_ns[keep]])
        self._wrench = np.concatenate([self._wrench, values[keep]])

    def _ready(self, refused: list[str]) -> np.ndarray:
        """The rows of the waiting poses that the wrench has passed."""
        if not len(self._wrench_ns) or not len(self._pose_ns):
            self._trim_wrench()
            return np.zeros((0, ROW_WIDTH))
        early = self._pose_ns < self._wrench_ns[0]
        if early.any():  # before the first wrench: a bag would leave them out too
            refused += ["pose stamped before the first wrench sample"] * int(early.sum())
            self._pose_ns, self._poses = self._pose_ns[~early], self._poses[~early]
        done = self._pose_ns <= self._wrench_ns[-1]
        _, wrench = ros_messages.wrench_at(self._pose_ns[done], self._wrench_ns,
                                                self._wrench)
        n = int(done.sum())
        rows = np.empty((n, ROW_WIDTH))
        rows[:, 0] = np.arange(self.next_seq, self.next_seq + n)
        rows[:, 1] = ros_messages.stamps_s(self._pose_ns[done])
        rows[:, 2:9] = self._poses[done]
        rows[:, 9:] = wrench
        self.next_seq += n
        self._pose_ns, self._poses = self._pose_ns[~done], self._poses[~done]
        self._trim_wrench()
        return rows

    def _trim_wrench(self) -> None:
        """Keep the wrench from the last sample at or before the oldest pose still to
        come (waiting, or after the last one taken): all the next rows can need."""
        oldest = (self._pose_ns[0] if len(self._pose_ns) else self._last_pose_ns)
        first = 0 if oldest is None else max(
            int(np.searchsorted(self._wrench_ns, oldest, side="right")) - 1, 0)
        first = max(first, len(self._wrench_ns) - MAX_WRENCH)
        self._wrench_ns, self._wrench = self._wrench_ns[first:], self._wrench[first:]


def _increasing(stamp_ns: np.ndarray, last: int | None) -> np.ndarray:
    """Which stamps are later than ``last`` and than every stamp before them: those
    taken (a refused stamp is no later than one taken, so it raises no bar)."""
    if not len(stamp_ns):
        return np.zeros(0, bool)
    bar = np.maximum.accumulate(np.concatenate(([np.iinfo(np.int64).min if last is None
                                                 else last], stamp_ns[:-1])))
    return stamp_ns > bar
