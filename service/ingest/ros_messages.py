"""ROS 2 poses and wrenches in CDR, decoded many at a time, and the two streams aligned.

A rig on ROS 2 (docs/ros2.md) sends the forceps' pose as ``geometry_msgs/msg/PoseStamped``
or ``TransformStamped`` and the jaw's wrench as ``WrenchStamped``, each in CDR, the
bytes ROS 2 both records (rosbag2) and publishes (DDS, and Zenoh's ROS 2 bridge as they
are): a 4-byte encapsulation header (CDR, little- or big-endian), then the fields in
order, each aligned to its own size counted from the header's end::

    int32 sec, uint32 nanosec, uint32 n + n bytes frame_id (NUL included),
    [uint32 n + n bytes child_frame_id]   TransformStamped only
    float64 x 7: position x y z, orientation x y z w (pose)
    float64 x 6: force x y z, torque x y z (wrench)

Once the lengths of its strings are known a message has a fixed layout, so the messages
of one layout are read with one numpy view rather than one Python call each: rosbags'
``deserialize_cdr`` takes about 5 µs a message, 3.3 s for the 660,000 messages of ten
minutes at 100 Hz with a 1 kHz wrench. The tests hold the results against rosbags'
own deserialiser.

`align` puts the two streams on the pose's clock: each pose stamp gets the wrench
interpolated linearly between the two wrench samples around it, from the stamps alone,
so a live session (`service.live.ros_feed`) and an imported bag compute every sample
alike. Nothing here raises on a bad message: `decode` returns why each one could not
be read, and the callers decide (a bag names the first, a live session counts them).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped")
WRENCH_TYPES = ("geometry_msgs/msg/WrenchStamped",)
#: Per message type: the strings after the header's frame_id, and the float64 values.
_LAYOUTS = {"geometry_msgs/msg/PoseStamped": (0, 7),
            "geometry_msgs/msg/TransformStamped": (1, 7),
            "geometry_msgs/msg/WrenchStamped": (0, 6)}
#: Encapsulation kinds (the header's second byte; the first is 0): plain CDR only, the
#: one ROS 2 uses for these types (parameter lists are for mutable types).
_CDR_BE, _CDR_LE = 0, 1
#: Bytes a writer may pad a message with past its last field (to a multiple of 4).
_MAX_PADDING = 3
#: Messages of one length copied together when a stream mixes lengths.
_BLOCK = 16_384
#: Longer than any pose or wrench message (76 to 108 bytes with short frame ids): a
#: longer one is refused unread. Also keeps every offset below 2**20 (`_read_rows`).
MAX_MESSAGE_BYTES = 4096
_NS = 1_000_000_000


@dataclass
class Stream:
    """The messages of one topic or key that could be read, in the order they came.

    Attributes
    ----------
    stamp_ns : ndarray of int64, shape (n,)
        ``header.stamp`` in nanoseconds.
    values : ndarray of float64, shape (n, 7) or (n, 6)
        A pose's ``px, py, pz, qw, qx, qy, qz`` (the quaternion reordered to ``w`` first,
        as a recording holds it), or a wrench's ``fx, fy, fz, tx, ty, tz``.
    frame_ids : list of str
        The distinct ``header.frame_id`` values, in order of first appearance.
    frame_of : ndarray of intp, shape (n,)
        Each message's frame id, as an index into `frame_ids`.
    index : ndarray of intp, shape (n,)
        Each message's position among the payloads decoded.
    problems : list of (int, str)
        The payloads that could not be read: their position and why.
    """

    stamp_ns: np.ndarray
    values: np.ndarray
    frame_ids: list[str]
    frame_of: np.ndarray
    index: np.ndarray
    problems: list[tuple[int, str]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.stamp_ns)


def empty_stream(msgtype: str) -> Stream:
    """A stream of no message of ``msgtype``."""
    width = _LAYOUTS[msgtype][1]
    return Stream(np.zeros(0, np.int64), np.zeros((0, width)), [], np.zeros(0, np.intp),
                  np.zeros(0, np.intp))


def decode(payloads: Sequence[bytes], msgtype: str) -> Stream:
    """Read CDR messages of one type, many at a time.

    Parameters
    ----------
    payloads : sequence of bytes
        Serialised messages, each with its encapsulation header.
    msgtype : str
        One of `POSE_TYPES` or `WRENCH_TYPES`.

    Returns
    -------
    Stream
        The messages read, and for each one that could not be, why: not CDR, cut short,
        a string without its NUL, a nanosecond count of a second or more, or bytes left
        over past the last field.
    """
    n_strings, width = _LAYOUTS[msgtype]
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    parts, problems = [], []
    for index in np.flatnonzero(lengths > MAX_MESSAGE_BYTES).tolist():
        problems.append((index, f"{lengths[index]} bytes: more than any {msgtype} of a rig "
                                f"({MAX_MESSAGE_BYTES} at most)"))
    for length in np.unique(lengths[lengths <= MAX_MESSAGE_BYTES]).tolist():
        where = np.flatnonzero(lengths == length)
        if length < _SHORTEST:
            problems += [(int(i), f"{length} bytes: too short for a stamped message")
                         for i in where]
            continue
        whole = len(where) == len(payloads)  # the rule: one length for all
        for block in range(0, len(where), len(where) if whole else _BLOCK):
            index = where if whole else where[block:block + _BLOCK]
            joined = b"".join(payloads if whole else [payloads[i] for i in index.tolist()])
            rows = np.frombuffer(joined, dtype=np.uint8).reshape(len(index), length)
            parts.append(_read_rows(rows, index, n_strings, width, problems))
    problems.sort()
    if not parts:
        stream = empty_stream(msgtype)
        stream.problems = problems
        return stream
    index = np.concatenate([p[0] for p in parts])
    order = np.argsort(index, kind="stable")
    # Each block numbered its own frame ids: one code per distinct name, then the codes
    # renumbered in order of first appearance.
    codes: dict[str, int] = {}
    names = [name for part in parts for name in part[3]]
    canonical = np.array([codes.setdefault(name, len(codes)) for name in names], np.intp)
    bases = np.cumsum([0] + [len(part[3]) for part in parts[:-1]])
    frame_of = np.concatenate([base + part[4] for base, part in zip(bases, parts,
                                                                      strict=True)])
    frame_of = canonical[frame_of[order]] if len(frame_of) else frame_of
    present, first = np.unique(frame_of, return_index=True)
    ranked = present[np.argsort(first)]
    renumber = np.zeros(len(codes), np.intp)
    renumber[ranked] = np.arange(len(ranked))
    by_code = list(codes)
    return Stream(stamp_ns=np.concatenate([p[1] for p in parts])[order],
                  values=np.concatenate([p[2] for p in parts])[order],
                  frame_ids=[by_code[code] for code in ranked.tolist()],
                  frame_of=renumber[frame_of], index=index[order], problems=problems)


def _u32(rows: np.ndarray, offset, big: np.ndarray) -> np.ndarray:
    """The uint32 at ``offset`` of each row (one offset for all, or one per row)."""
    if isinstance(offset, int):
        raw = np.ascontiguousarray(rows[:, offset:offset + 4])
    else:
        raw = np.ascontiguousarray(np.take_along_axis(rows, offset[:, None] + _FOUR, axis=1))
    value = raw.view("<u4")[:, 0]
    if big.any():
        value = np.where(big, raw.view(">u4")[:, 0], value)
    return value.astype(np.int64)


_FOUR = np.arange(4)


#: Encapsulation header, stamp, a string's length and its NUL.
_SHORTEST = 17


def _read_rows(rows: np.ndarray, index: np.ndarray, n_strings: int, width: int,
               problems: list) -> tuple:
    """Decode equal-length messages (``rows``, one per message, at ``index``): the index,
    stamp and values of those read, their distinct frame ids and each one's (an index
    into those); the others are added to ``problems``."""
    n, length = rows.shape
    nothing = (index[:0], np.zeros(0, np.int64), np.zeros((0, width)), [],
               np.zeros(0, np.intp))
    ok = np.ones(n, bool)
    reasons = np.full(n, "", dtype=object)

    def refuse(bad: np.ndarray, why) -> None:
        new = bad & ok
        reasons[new] = why if isinstance(why, str) else why[new]
        ok[new] = False

    refuse((rows[:, 0] != 0) | (rows[:, 1] > _CDR_LE),
           "not CDR (its encapsulation header is neither 00 00 nor 00 01)")
    big = rows[:, 1] == _CDR_BE
    nanosec = _u32(rows, 8, big)
    refuse(nanosec >= _NS, "stamp.nanosec is a second or more")
    frame_len = _u32(rows, 12, big)
    string_len, end = frame_len, 16 + frame_len  # bytes from the message's start
    for k in range(n_strings + 1):
        refuse(string_len < 1, "a string without its NUL")
        refuse(end > length, f"{length} bytes: cut short in a string")
        last = np.clip(end - 1, 0, length - 1)
        refuse(rows[np.arange(n), last] != 0, "a string without its NUL")
        if k < n_strings:  # the next string's length, aligned to 4 past this one
            at = np.where(ok, 4 + _ceil(end - 4, 4), 0)
            refuse(at + 4 > length, f"{length} bytes: cut short in child_frame_id")
            string_len = _u32(rows, np.where(ok, at, 0), big)
            end = np.where(ok, at + 4 + string_len, 16)
    values_at = 4 + _ceil(end - 4, 8)
    left = length - (values_at + 8 * width)
    refuse(left < 0, f"{length} bytes: cut short in its values")
    if (left > _MAX_PADDING).any():
        refuse(left > _MAX_PADDING, np.array(
            [f"{x} bytes left over past its last field" for x in left.tolist()], object))
    problems.extend((int(i), str(r)) for i, r in zip(index[~ok], reasons[~ok], strict=True))
    good = np.flatnonzero(ok)
    if not len(good):
        return nothing
    rows, big, frame_len, values_at = rows[good], big[good], frame_len[good], values_at[good]
    sec = _u32(rows, 4, big)
    stamp = np.where(sec >= 2**31, sec - 2**32, sec) * _NS + nanosec[good]
    values = np.zeros((len(good), width))
    names: list[str] = []
    of = np.zeros(len(good), np.intp)
    # One layout per (endianness, offset of the values, frame id length): a view each.
    layouts = (big.astype(np.int64) << 40) | (values_at << 20) | frame_len
    for layout in _distinct(layouts):
        same = np.flatnonzero(layouts == layout)
        is_big, at, flen = layout >> 40, (layout >> 20) & 0xFFFFF, layout & 0xFFFFF
        raw = np.ascontiguousarray(rows[same, at:at + 8 * width])
        block = raw.view(">f8" if is_big else "<f8").astype(np.float64)
        values[same] = block[:, [0, 1, 2, 6, 3, 4, 5]] if width == 7 else block
        text = rows[same, 16:16 + flen - 1]
        if (text == text[0]).all():  # the rule again: one frame id throughout
            ids, inverse = text[:1], np.zeros(len(same), np.intp)
        else:
            ids, inverse = np.unique(text, axis=0, return_inverse=True)
        of[same] = len(names) + inverse.reshape(-1)
        names += [bytes(row).decode("utf-8", "replace") for row in ids]
    return index[good], stamp, values, names, of


def _distinct(keys: np.ndarray) -> list[int]:
    """The distinct values of ``keys``; at once when all are one."""
    return [int(keys[0])] if (keys == keys[0]).all() else np.unique(keys).tolist()


def _ceil(x, k: int):
    return (x + k - 1) // k * k


# -- the two streams on one clock ---------------------------------------------------------

#: A step between two messages of one stream larger than this is a gap, whatever the rate.
GAP_S = 0.1
#: ... and so is one larger than this many times the stream's median step.
GAP_STEPS = 5


def wrench_at(pose_ns: np.ndarray, wrench_ns: np.ndarray, wrench: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """The wrench at each pose stamp, interpolated linearly between the wrench samples
    around it.

    Parameters
    ----------
    pose_ns : ndarray of int64, shape (n,)
    wrench_ns : ndarray of int64, shape (m,)
        Strictly increasing.
    wrench : ndarray, shape (m, 6)

    Returns
    -------
    inside : ndarray of bool, shape (n,)
        The poses within the wrench's span (from its first stamp to its last).
    values : ndarray, shape (inside.sum(), 6)
        The wrench at those poses.

    Notes
    -----
    The weight of the right-hand sample is computed from integer nanoseconds relative to
    the left-hand one, so the value at a pose depends on those two samples alone: a live
    session that sees the wrench a few messages at a time gets the same numbers as a bag
    read whole.
    """
    if not len(wrench_ns):
        return np.zeros(len(pose_ns), bool), np.zeros((0, 6))
    inside = (pose_ns >= wrench_ns[0]) & (pose_ns <= wrench_ns[-1])
    at = pose_ns[inside]
    left = np.clip(np.searchsorted(wrench_ns, at, side="right") - 1, 0, len(wrench_ns) - 1)
    right = np.minimum(left + 1, len(wrench_ns) - 1)
    span = (wrench_ns[right] - wrench_ns[left]).astype(np.float64)
    weight = np.divide((at - wrench_ns[left]).astype(np.float64), span,
                       out=np.zeros(len(at)), where=span > 0)
    return inside, wrench[left] + weight[:, None] * (wrench[right] - wrench[left])


def stamps_s(stamp_ns: np.ndarray) -> np.ndarray:
    """Stamps as the seconds of a recording's ``t``: ``sec + nanosec / 1e9``."""
    sec, nanosec = np.divmod(stamp_ns, _NS)
    return sec.astype(np.float64) + nanosec / 1e9


def stamp_text(stamp_ns) -> str:
    """A stamp as exactly as ROS gives it, ``sec.nanosec`` seconds (a float64 of the
    seconds since 1970 keeps only a tenth of a microsecond)."""
    sec, nanosec = divmod(int(stamp_ns), _NS)
    return f"{sec}.{nanosec:09d} s"


def first_disorder(stamp_ns: np.ndarray) -> int | None:
    """The first message stamped no later than the one before it, or None."""
    bad = np.flatnonzero(np.diff(stamp_ns) <= 0)
    return int(bad[0]) + 1 if len(bad) else None


def first_gap(stamp_ns: np.ndarray) -> int | None:
    """The first message that follows a gap (see `GAP_S`, `GAP_STEPS`), or None."""
    if len(stamp_ns) < 3:
        return None
    steps = np.diff(stamp_ns)
    limit = max(GAP_S * _NS, GAP_STEPS * float(np.median(steps)))
    bad = np.flatnonzero(steps > limit)
    return int(bad[0]) + 1 if len(bad) else None
