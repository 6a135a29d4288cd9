"""MCAP files read record by record: each topic's message type, count and message data.

The mcap library parses the records that hold structure (schemas, channels, chunks);
the message records, hundreds of thousands a file, are walked here with ``struct``,
their data kept as views into the file or the decompressed chunk: the library's own
reader takes 11 µs a message and rosbags' 4 µs, where a bag of ten minutes with a
1 kHz wrench holds 660,000.

An upload is a file someone sent, so nothing here trusts a length: a record that runs
past its end, a chunk whose data is not the size its header says, or a file that
decompresses to more than `MAX_BYTES` in all is refused with a ValueError before any
more is read or allocated.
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
_RECORD = struct.Struct("<BQ")  # opcode, length: the head of every record
_CHANNEL_ID = struct.Struct("<H")
#: A message record's fields before its data: channel id, sequence, log and publish time.
_MESSAGE_HEAD = 2 + 4 + 8 + 8


@dataclass
class Content:
    """What MCAP files hold, by topic."""

    #: Topic -> its message type (its schema's name).
    types: dict[str, str] = field(default_factory=dict)
    #: Topic -> the data of its messages, in the order recorded.
    messages: dict[str, list[memoryview]] = field(default_factory=dict)
    _by_channel: dict[int, list[memoryview]] = field(default_factory=dict)
    _schemas: dict[int, str] = field(default_factory=dict)
    _left: int = MAX_BYTES


def read(files: list[bytes]) -> Content:
    """The topics and messages of MCAP files (a split bag's, in order): the data section
    of each, record by record, up to its end (the summary after it repeats what it
    holds).

    Raises
    ------
    ValueError
        Not an MCAP file, a record cut short or running past its end, a chunk compressed
        otherwise than with zstd or lz4, or not of the size it says, or more than
        `MAX_BYTES` of records in all; mcap's own errors for a malformed record.
    """
    content = Content()
    for data in files:
        if not data.startswith(MAGIC):
            raise ValueError("it does not start with the MCAP magic")
        _walk(data, len(MAGIC), len(data), content, top=True)
    return content


def _walk(data: bytes, at: int, end: int, content: Content, top: bool = False) -> None:
    view = memoryview(data)
    record, channel_id = _RECORD.unpack_from, _CHANNEL_ID.unpack_from
    by_channel = content._by_channel
    while at < end:
        if at + _RECORD.size > end:
            raise ValueError("a record is cut short")
        opcode, length = record(data, at)
        start = at + _RECORD.size
        at = start + length
        if at > end:
            raise ValueError(f"a record of {length} bytes runs past the end")
        if opcode == Opcode.MESSAGE:
            target = by_channel.get(channel_id(data, start)[0])
            if target is not None:
                target.append(view[start + _MESSAGE_HEAD:at])
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(_stream(view[start:at]))
            content.types[channel.topic] = content._schemas.get(channel.schema_id, "")
            by_channel[channel.id] = content.messages.setdefault(channel.topic, [])
        elif opcode == Opcode.SCHEMA:
            schema = Schema.read(_stream(view[start:at]))
            content._schemas[schema.id] = schema.name
        elif top and opcode == Opcode.CHUNK:
            records = _inflate(Chunk.read(_stream(view[start:at])), content)
            _walk(records, 0, len(records), content)
        elif top and opcode == Opcode.DATA_END:
            return


def _inflate(chunk: Chunk, content: Content) -> bytes:
    """A chunk's records, decompressed to at most the size its header says, within
    what the files may still hold."""
    size = chunk.uncompressed_size
    if size > content._left:
        raise ValueError(f"more than {MAX_BYTES} bytes of records once decompressed")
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
