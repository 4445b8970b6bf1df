"""Reading recordings back (with the `mcap` package's readers) and recovering unfinished files."""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from .mcapfile import McapWriter, key_expr


@dataclass(frozen=True)
class Recorded:
    topic: str          # the key expression it was received on (the channel topic without its '/')
    msgtype: str        # schema name, pkg/msg/Name
    log_time: int       # ns, when the recorder received it
    publish_time: int   # ns, the header stamp (or log_time when the message has none)
    data: bytes         # the CDR payload exactly as received


def matches(topic: str, patterns: Iterable[str] | None) -> bool:
    """Whether a key expression falls inside any of the Zenoh key-expression patterns (None: all)."""
    if patterns is None:
        return True
    patterns = list(patterns)
    return any(zenoh.KeyExpr(p).intersects(zenoh.KeyExpr(topic)) for p in patterns)


def recording_files(path: str | os.PathLike) -> list[Path]:
    """A recording: one .mcap file, or a directory of rotated files in recording order."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"{path}: no .mcap files")
        return files
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such recording")
    return [path]


def read(path: str | os.PathLike, keys: Iterable[str] | None = None) -> Iterator[Recorded]:
    """Messages of a finished recording in log-time order, optionally only keys matching patterns.

    A file without a footer (the recorder was killed) is refused: run `recover` on it first.
    """
    keys = list(keys) if keys is not None else None
    for file in recording_files(path):
        with open(file, "rb") as fh:
            try:
                reader = make_reader(fh)
                summary = reader.get_summary()
            except (McapError, ValueError, OSError) as exc:
                raise ValueError(f"{file}: not a finished MCAP file ({exc}); "
                                 f"run `python -m runtime.recording recover` on it") from None
            if summary is None:
                raise ValueError(f"{file}: no summary section; run recover on it")
            topics = [c.topic for c in summary.channels.values() if matches(key_expr(c.topic), keys)]
            if not topics:
                continue
            for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                yield Recorded(key_expr(channel.topic), schema.name if schema else "", message.log_time,
                               message.publish_time, message.data)


@dataclass(frozen=True)
class Recovery:
    messages: int
    chunks_ok: bool       # False if the input ended inside a record (the usual kill -9 case)
    reason: str           # why reading stopped


def recover(source: str | os.PathLike, target: str | os.PathLike, **writer_options) -> Recovery:
    """Rebuild a readable MCAP from a file without footer: every message up to the last complete
    chunk. The non-seeking reader yields records in file order and raises at the torn one."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    out_channels: dict[int, int] = {}
    count = 0
    reason = "footer reached: the file was complete"
    complete = True
    writer = McapWriter(target, **writer_options)
    try:
        with open(source, "rb") as fh:
            try:
                for record in StreamReader(fh, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        if record.channel_id not in out_channels:
                            channel = channels[record.channel_id]
                            schema = schemas[channel.schema_id]
                            out_channels[record.channel_id] = writer.channel(
                                key_expr(channel.topic), schema.name, schema.data.decode())
                        writer.add_message(out_channels[record.channel_id], record.log_time,
                                           record.publish_time, record.data)
                        count += 1
            except (McapError, ValueError, KeyError, EOFError, struct.error) as exc:  # a torn record
                complete = False
                reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    finally:
        writer.finish()
    return Recovery(count, complete, reason)
