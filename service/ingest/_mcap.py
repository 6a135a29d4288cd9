"""MCAP files read record by record: each topic's message type, count and message data.

The mcap library parses the records that hold structure (schemas, channels, chunks);
the message records, hundreds of thousands a file, are walked here with ``struct``,
their data kept as views into the file or the decompressed chunk: the library's own
reader takes 11 µs a message and rosbags' 4 µs, where a bag of ten minutes with a
1 kHz wrench holds 660,000.

An upload is a file someone sent, so nothing here trusts a length: a record that runs
past its end, a chunk whose data is not the size its header says, a file that
decompresses to more than `MAX_BYTES` in all or to more than `MAX_RATIO` times its own
size, a chunk holding records other than schemas, channels and messages, or more than
`MAX_MESSAGES` messages are refused with a ValueError before any more is read or
allocated. Only the messages of the topics whose type is asked for are kept; the others
are counted.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema

MAGIC = b"\x89MCAP0\r\n"
#: Bytes of records a bag may hold in all, decompressed: about two hours of a 100 Hz
#: pose and a 1 kHz wrench (82 MB for ten minutes).
MAX_BYTES = 1 << 30
#: Decompressed records per byte of file at most: zstd makes real bags 2 to 4 times
#: smaller; what expands a hundredfold is not a recording.
MAX_RATIO = 64
#: Message records at most: 2.5 hours of a 100 Hz pose and a 1 kHz wrench.
MAX_MESSAGES = 10_000_000
#: The records a chunk may hold (the MCAP specification's); outside chunks, any.
_IN_CHUNKS = frozenset(int(op) for op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE))
_ANYWHERE = None
_MESSAGE = int(Opcode.MESSAGE)
_RECORD = struct.Struct("<BQ")  # opcode, length: the head of every record
_CHANNEL_ID = struct.Struct("<H")
#: A message record's fields before its data: channel id, sequence, log and publish time.
_MESSAGE_HEAD = 2 + 4 + 8 + 8


@dataclass
class Content:
    """What MCAP files hold, by topic."""

    #: Topic -> its message type (its schema's name).
    types: dict[str, str] = field(default_factory=dict)
    #: Topic -> its number of messages.
    counts: dict[str, int] = field(default_factory=dict)
    #: Topic -> the data of its messages, in the order recorded (of the types kept).
    messages: dict[str, list[memoryview]] = field(default_factory=dict)
    #: The message types whose messages are kept.
    keep: tuple[str, ...] = ()
    #: Channel id -> the list of its topic's messages (kept) or its topic (counted).
    _by_channel: dict[int, list[memoryview]] = field(default_factory=dict)
    _others: dict[int, str] = field(default_factory=dict)
    _schemas: dict[int, str] = field(default_factory=dict)
    _left: int = MAX_BYTES
    _messages_left: int = MAX_MESSAGES


def read(files: list[bytes], keep: tuple[str, ...]) -> Content:
    """The topics of MCAP files (a split bag's, in order), and the messages of those
    whose type is in ``keep``: the data section of each file, record by record, up to
    its end (the summary after it repeats what it holds).

    Raises
    ------
    ValueError
        Not an MCAP file, a record cut short or running past its end, a chunk compressed
        otherwise than with zstd or lz4, or not of the size it says, or holding another
        record than a schema, a channel or a message, more than `MAX_BYTES` of records
        or `MAX_RATIO` times the files' size, more than `MAX_MESSAGES` messages. mcap,
        zstandard and lz4 raise errors of their own for what they cannot read.
    """
    content = Content(keep=keep, _left=min(MAX_BYTES, MAX_RATIO * sum(map(len, files))),
                      _messages_left=MAX_MESSAGES)
    for data in files:
        if not data.startswith(MAGIC):
            raise ValueError("it does not start with the MCAP magic")
        _walk(data, len(MAGIC), len(data), content, top=True)
    content.counts.update({topic: len(kept) for topic, kept in content.messages.items()})
    return content


def _walk(data: bytes, at: int, end: int, content: Content, top: bool = False) -> None:
    # Hundreds of thousands of passes: everything the message branch needs is local.
    view = memoryview(data)
    record, channel_id, head = _RECORD.unpack_from, _CHANNEL_ID.unpack_from, _RECORD.size
    by_channel, others = content._by_channel, content._others
    counts, messages = content.counts, content.messages
    message, allowed, left = _MESSAGE, _ANYWHERE if top else _IN_CHUNKS, content._messages_left
    while at < end:
        if at + head > end:
            raise ValueError("a record is cut short")
        opcode, length = record(data, at)
        start = at + head
        at = start + length
        if at > end:
            raise ValueError(f"a record of {length} bytes runs past the end")
        if opcode == message:
            if length < _MESSAGE_HEAD:
                raise ValueError("a message record is cut short")
            channel = channel_id(data, start)[0]
            target = by_channel.get(channel)
            if target is not None:
                target.append(view[start + _MESSAGE_HEAD:at])
            elif channel in others:
                counts[others[channel]] += 1
            left -= 1
            if left < 0:
                raise ValueError(f"more than {MAX_MESSAGES} messages")
            continue
        if allowed is not None and opcode not in allowed:
            raise ValueError(f"a chunk holds a record of opcode {opcode:#04x}")
        if opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(view[start:at]))
            msgtype = content._schemas.get(channel.schema_id, "")
            content.types[channel.topic] = msgtype
            counts.setdefault(channel.topic, 0)
            if msgtype in content.keep:
                by_channel[channel.id] = messages.setdefault(channel.topic, [])
            else:
                others[channel.id] = channel.topic
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(view[start:at]))
            content._schemas[schema.id] = schema.name
        elif top and opcode == Opcode.CHUNK:
            records = _inflate(Chunk.read(_stream(view[start:at])), content)
            content._messages_left = left
            _walk(records, 0, len(records), content)
            left = content._messages_left
        elif top and opcode == Opcode.DATA_END:
            break
    content._messages_left = left


def _inflate(chunk: Chunk, content: Content) -> bytes:
    """A chunk's records, decompressed to at most the size its header says, within
    what the files may still hold."""
    size = chunk.uncompressed_size
    if size > content._left:
        raise ValueError(f"more records once decompressed than a bag of its size holds "
                         f"(at most {MAX_RATIO} times its size, {MAX_BYTES} bytes)")
    content._left -= size
    if chunk.compression == "":
        records = chunk.data
    elif chunk.compression == "zstd":
        # A frame may say any size: read one byte past the chunk's, never more.
        with zstandard.ZstdDecompressor().stream_reader(
                io.BytesIO(chunk.data), read_across_frames=True) as reader:
            parts, got = [], 0
            while got <= size and (part := reader.read(size + 1 - got)):
                parts.append(part)
                got += len(part)
            records = b"".join(parts)
    elif chunk.compression == "lz4":
        records = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1)
    else:
        raise ValueError(f"a chunk compressed with {chunk.compression!r} (zstd or lz4 "
                         "are read)")
    if len(records) != size:
        raise ValueError(f"a chunk of {len(records)} bytes says it holds {size}")
    return records


def _stream(record: memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(record))
