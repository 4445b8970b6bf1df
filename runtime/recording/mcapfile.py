"""Writing MCAP recordings: chunked, compressed, ros2msg schemas, cdr payloads as received.

The files follow the MCAP `ros2` profile, so ROS 2 bag tools take them: each key is a channel
under its ROS topic name (`ros_topic`) with the `offered_qos_profiles` metadata the profile requires.

The `mcap` package's Writer compresses at a fixed zstd level and copies each payload several times;
at ~95 MB/s of camera frames on two cores that matters, so this writer packs Message and Chunk
records itself (one copy of the payload into the chunk buffer), compresses with a configurable
level, and writes every finished chunk straight to the OS so that a kill -9 loses only the chunk in
progress. The record layouts are the MCAP spec's; the small records use `mcap.records`.
Files are read back with the `mcap` package's readers (independent of this code).
"""
from __future__ import annotations

import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, MessageIndex, Schema,
                          Statistics, SummaryOffset)

from schemas import codec, keys

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
LIBRARY = "loader-recorder"
Compression = Literal["zstd", "lz4", "none"]

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")          # opcode, record length, channel, sequence, log, publish
_CHUNK_HEAD = struct.Struct("<BQQQQI")            # opcode, length, start, end, uncompressed size, crc
_CDR_STAMP = {b"\x00\x01": struct.Struct("<iI"), b"\x00\x00": struct.Struct(">iI")}  # by CDR encapsulation

# The ros2 profile requires this channel metadata; `ros2 bag play` offers it to subscribers. One
# profile, rmw_qos_profile_default, in the YAML rosbag2 writes since Jazzy (policies by name, which
# Humble's reader does not take; durations {0, 0}: unspecified, the DDS default). Zenoh publishers
# set none of these, so the ROS default is what a subscriber expects.
OFFERED_QOS_PROFILES = """\
- history: keep_last
  depth: 10
  reliability: reliable
  durability: volatile
  deadline:
    sec: 0
    nsec: 0
  lifespan:
    sec: 0
    nsec: 0
  liveliness: system_default
  liveliness_lease_duration:
    sec: 0
    nsec: 0
  avoid_ros_namespace_conventions: false"""


def ros_topic(expr: str) -> str:
    """The ROS 2 topic a key expression is recorded under: ROS names are absolute ('/' first),
    Zenoh key expressions never start with '/'."""
    return "/" + expr


def key_expr(topic: str) -> str:
    """The key expression of a channel topic; files written before topics had their '/' read the
    same."""
    return topic.removeprefix("/")


def stamp_first(msgtype: str) -> bool:
    """True if the message type's first field is a header or a time (its stamp is at CDR offset 4)."""
    first = next(line for line in codec.schema_text(msgtype).splitlines()
                 if line.strip() and not line.startswith("#"))
    return first.split()[0] in ("std_msgs/Header", "builtin_interfaces/Time")


def header_stamp_ns(payload: bytes | bytearray | memoryview) -> int | None:
    """The stamp at the start of a CDR message (std_msgs/Header or Time first), None if unreadable."""
    layout = _CDR_STAMP.get(bytes(payload[:2]))
    if layout is None or len(payload) < 12:
        return None
    sec, nanosec = layout.unpack_from(payload, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


class _Compressor:
    def __init__(self, kind: Compression, level: int):
        self.name = "" if kind == "none" else kind
        if kind == "zstd":
            self._zstd = zstandard.ZstdCompressor(level=level)
            self.compress = self._zstd.compress
        elif kind == "lz4":
            self.compress = lambda data: lz4.frame.compress(data, compression_level=level)
        elif kind == "none":
            self.compress = bytes
        else:
            raise ValueError(f"unknown compression {kind!r} (zstd, lz4, none)")


@dataclass
class WriterStats:
    messages: int = 0
    chunks: int = 0
    bytes_in: int = 0      # payload bytes
    bytes_out: int = 0     # file bytes


class McapWriter:
    """One MCAP file. add_message() appends to the open chunk; a chunk is written when it holds
    chunk_size bytes or when close_chunk() is called (the recorder does that on a timer)."""

    def __init__(self, path: str | os.PathLike, *, compression: Compression = "zstd", level: int = 1,
                 chunk_size: int = 4 << 20):
        self.path = Path(path)
        self._fh = open(self.path, "xb", buffering=0)   # unbuffered: a written chunk is in the OS
        self._compressor = _Compressor(compression, level)
        self._chunk_size = chunk_size
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[str, Channel] = {}
        self._sequence: dict[int, int] = {}
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start = self._chunk_end = 0
        self._chunk_opened = 0.0
        self._chunk_indexes: list[ChunkIndex] = []
        self._counts: dict[int, int] = {}
        self._start_time = self._end_time = None
        self.stats = WriterStats()
        self._offset = 0
        self._write(MAGIC)
        self._write_records(Header(profile=PROFILE, library=LIBRARY))

    # --- low level
    def _write(self, data) -> None:
        view = memoryview(data)
        while view:                      # a raw file may write less than asked
            written = self._fh.write(view)
            view = view[written:]
            self._offset += written
        self.stats.bytes_out = self._offset

    def _write_records(self, *records) -> None:
        builder = RecordBuilder()
        for record in records:
            record.write(builder)
        self._write(builder.end())

    # --- schemas and channels
    def channel(self, expr: str, schema_name: str, schema_text: str) -> int:
        """The channel id of a key expression (registered, with its ros2msg schema, on first use)."""
        channel = self._channels.get(expr)
        if channel is not None:
            return channel.id
        schema = self._schemas.get(schema_name)
        if schema is None:
            schema = Schema(id=len(self._schemas) + 1, name=schema_name, encoding="ros2msg",
                            data=schema_text.encode())
            self._schemas[schema_name] = schema
            self._write_records(schema)
        channel = Channel(id=len(self._channels) + 1, topic=ros_topic(expr), message_encoding="cdr",
                          schema_id=schema.id, metadata={"offered_qos_profiles": OFFERED_QOS_PROFILES})
        self._channels[expr] = channel
        self._counts[channel.id] = 0
        self._sequence[channel.id] = 0
        self._write_records(channel)
        return channel.id

    def key_channel(self, key: keys.Key, expr: str) -> int:
        """A key table row's channel: schema named like ROS 2 bags do (pkg/msg/Name)."""
        return self.channel(expr, key.msgtype, codec.schema_text(key.msgtype))

    # --- messages
    def add_message(self, channel_id: int, log_time: int, publish_time: int, data) -> None:
        if not self._chunk:
            self._chunk_start = self._chunk_end = log_time
            self._chunk_opened = time.monotonic()
        sequence = self._sequence[channel_id] = self._sequence[channel_id] + 1
        self._chunk_index.setdefault(channel_id, []).append((log_time, len(self._chunk)))
        self._chunk += _MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence,
                                          log_time, publish_time)
        self._chunk += data
        self._chunk_start = min(self._chunk_start, log_time)
        self._chunk_end = max(self._chunk_end, log_time)
        self._counts[channel_id] += 1
        self.stats.messages += 1
        self.stats.bytes_in += len(data)
        self._start_time = log_time if self._start_time is None else min(self._start_time, log_time)
        self._end_time = log_time if self._end_time is None else max(self._end_time, log_time)
        if len(self._chunk) >= self._chunk_size:
            self.close_chunk()

    @property
    def open_chunk_bytes(self) -> int:
        """Bytes written to the open chunk but not yet to disk (lost if the process dies now)."""
        return len(self._chunk)

    def chunk_age(self) -> float:
        """Seconds since the open chunk got its first message (0 when none is open)."""
        return time.monotonic() - self._chunk_opened if self._chunk else 0.0

    def close_chunk(self) -> None:
        """Compress and write the open chunk and its message indexes."""
        if not self._chunk:
            return
        data = self._chunk
        compressed = self._compressor.compress(data)
        name = self._compressor.name.encode()
        start = self._offset
        body = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(compressed)
        self._write(_CHUNK_HEAD.pack(Opcode.CHUNK, body, self._chunk_start, self._chunk_end,
                                     len(data), zlib.crc32(data))
                    + struct.pack("<I", len(name)) + name + struct.pack("<Q", len(compressed)))
        self._write(compressed)
        chunk_length = self._offset - start
        index_start = self._offset
        builder = RecordBuilder()
        offsets = {}
        for channel_id, entries in self._chunk_index.items():
            offsets[channel_id] = index_start + builder.count
            MessageIndex(channel_id=channel_id, records=entries).write(builder)
        self._write(builder.end())
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=start, chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=self._offset - index_start, compression=self._compressor.name,
            compressed_size=len(compressed), uncompressed_size=len(data)))
        self.stats.chunks += 1
        self._chunk = bytearray()
        self._chunk_index = {}

    @property
    def size(self) -> int:
        """Bytes in the file so far plus the open chunk (uncompressed)."""
        return self._offset + len(self._chunk)

    def finish(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, chunk indexes) and
        the footer; the file then opens with a seeking reader."""
        self.close_chunk()
        self._write_records(DataEnd(data_section_crc=0))
        summary_start = self._offset
        builder = RecordBuilder()
        offsets = []

        def group(opcode, records):
            if not records:
                return
            begin = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=builder.count - begin))

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            message_count=self.stats.messages, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0, metadata_count=0,
            chunk_count=self.stats.chunks, message_start_time=self._start_time or 0,
            message_end_time=self._end_time or 0, channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        self._write(builder.end())
        self._write_records(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                   summary_crc=0))
        self._write(MAGIC)
        self._fh.close()

    def abandon(self) -> None:
        """Close the file as it is, without a summary (after a failed write its offsets cannot be
        trusted); `recover` reads it up to its last whole chunk."""
        self._fh.close()


class RotatingWriter:
    """Recording files in one directory, a new one whenever the current passes rotate_bytes.

    Files are named <prefix>_<UTC start time>_<index>.mcap so that they sort in recording order.
    """

    def __init__(self, directory: str | os.PathLike, *, prefix: str = "loader",
                 rotate_bytes: int = 1 << 30, compression: Compression = "zstd", level: int = 1,
                 chunk_size: int = 4 << 20):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._options = dict(compression=compression, level=level, chunk_size=chunk_size)
        self._stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self._prefix = prefix
        self._rotate_bytes = rotate_bytes
        self.files: list[Path] = []
        self.finished = WriterStats()    # totals of the files already closed
        self.current = self._open()

    def _open(self) -> McapWriter:
        path = self.directory / f"{self._prefix}_{self._stamp}_{len(self.files):04d}.mcap"
        self.files.append(path)
        return McapWriter(path, **self._options)

    def write(self, key: keys.Key, expr: str, log_time: int, publish_time: int, data) -> None:
        writer = self.current
        writer.add_message(writer.key_channel(key, expr), log_time, publish_time, data)
        if writer.size >= self._rotate_bytes:
            self.rotate()

    def rotate(self) -> None:
        self._finish_current()
        self.current = self._open()

    def _finish_current(self) -> None:
        self.current.finish()
        for name in ("messages", "chunks", "bytes_in", "bytes_out"):
            setattr(self.finished, name, getattr(self.finished, name) + getattr(self.current.stats, name))

    def totals(self) -> WriterStats:
        return WriterStats(*(getattr(self.finished, n) + getattr(self.current.stats, n)
                             for n in ("messages", "chunks", "bytes_in", "bytes_out")))

    def close(self) -> None:
        self._finish_current()

    def abandon(self) -> None:
        """Close the current file as it is (see McapWriter.abandon)."""
        self.current.abandon()
