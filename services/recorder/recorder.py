"""The recorder's core: Zenoh samples -> a bounded queue -> one writer thread -> rotating MCAP.

The Zenoh callback only looks the key up, copies the payload out of shared memory and queues it;
compression and disk writes happen on the writer thread, so a slow disk shows up as counted drops,
never as a stalled Zenoh thread.

A write that fails (a full disk, a file size limit, an I/O error) ends the recording: the error is
logged and counted once, `failure` says why, `on_failure` is called (the service stops and exits
non-zero), and nothing more is written to a file whose offsets can no longer be trusted; it is
left without its summary, and `python -m runtime.recording recover` reads it up to its last whole
chunk.
"""
from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass

from runtime.recording import RotatingWriter, header_stamp_ns, matches, stamp_first
from schemas import keys

from .settings import Settings

_STOP = object()


@dataclass
class RecorderCounts:
    received: int = 0    # samples on recorded keys
    ignored: int = 0     # samples on keys that are not in the key table
    unrecorded: int = 0  # samples on table keys marked not recorded, or filtered out
    dropped: int = 0     # queue full: the writer could not keep up
    written: int = 0
    write_errors: int = 0


class Recorder:
    def __init__(self, settings: Settings, directory: str, log=None, on_failure=None):
        self.settings = settings
        self.log = log
        self.counts = RecorderCounts()
        self.failure = ""            # why recording stopped ("" while it works)
        self._on_failure = on_failure
        self._lookup: dict[str, tuple[keys.Key, bool] | None] = {}
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._queued_bytes = 0
        self._limit = int(settings.queue_mib * (1 << 20))
        self._lock = threading.Lock()
        self.writer = RotatingWriter(directory, prefix=settings.prefix,
                                     rotate_bytes=int(settings.rotate_mib * (1 << 20)),
                                     compression=settings.compression,
                                     level=settings.compression_level,
                                     chunk_size=settings.chunk_kib << 10)
        # classify every table key now: the first lookup builds the typestore (~0.1 s), which must
        # not happen on a Zenoh thread while samples queue up behind it
        for key in keys.KEYS.values():
            if "{" not in key.expr:
                self._classify(key.expr)
        self._thread = threading.Thread(target=self._write_loop, name="mcap-writer", daemon=True)
        self._thread.start()

    def _classify(self, expr: str):
        """(key, has stamp) for a recorded key, None for anything else; cached per expression."""
        if expr in self._lookup:
            return self._lookup[expr]
        try:
            key = keys.by_expr(expr)
        except keys.UnknownKeyError:
            entry = None
            if self.log:
                self.log.warning("key not in the key table: ignored", extra={"key": expr})
            self._lookup[expr] = entry
            return entry
        if key.kind == "topic" and key.recorded and matches(expr, self.settings.keys):
            entry = (key, stamp_first(key.msgtype))
        else:
            entry = (key, None)
        self._lookup[expr] = entry
        return entry

    def on_sample(self, expr: str, payload_fn) -> None:
        """Zenoh thread: payload_fn() copies the payload (called only for a recorded key)."""
        received_ns = time.time_ns()
        entry = self._classify(expr)
        with self._lock:
            if entry is None:
                self.counts.ignored += 1
                return
            key, has_stamp = entry
            if has_stamp is None:
                self.counts.unrecorded += 1
                return
            self.counts.received += 1
        data = payload_fn()
        with self._lock:
            if self._queued_bytes + len(data) > self._limit:
                self.counts.dropped += 1
                return
            self._queued_bytes += len(data)
        self._queue.put((key, expr, received_ns, has_stamp, data))

    def _write_loop(self) -> None:
        max_age = self.settings.chunk_max_age_s
        while True:
            try:
                item = self._queue.get(timeout=max_age / 4)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                self._write(*item)
            if not self.failure and self.writer.current.chunk_age() >= max_age:
                self._guarded(self.writer.current.close_chunk)

    def _write(self, key, expr, received_ns, has_stamp, data) -> None:
        publish_ns = (header_stamp_ns(data) if has_stamp else None) or received_ns
        if self.failure:   # recording has stopped: what still comes is lost, and counted
            self.counts.dropped += 1
        elif self._guarded(self.writer.write, key, expr, received_ns, publish_ns, data):
            self.counts.written += 1
        with self._lock:
            self._queued_bytes -= len(data)

    def _guarded(self, fn, *args) -> bool:
        try:
            fn(*args)
            return True
        except OSError as exc:
            self._failed(exc)
            return False

    def _failed(self, exc: OSError) -> None:
        self.counts.write_errors += 1
        if self.failure:
            return
        path = self.writer.current.path
        self.failure = f"writing {path} failed: {exc}"
        if self.log:
            self.log.error("recording write failed: recording stopped", extra={
                "file": str(path), "error": str(exc), "errno": exc.errno, "written": self.counts.written,
                "recover": f"python -m runtime.recording recover {path} <out.mcap>"})
        if self._on_failure is not None:
            self._on_failure(self.failure)

    @property
    def queued_bytes(self) -> int:
        return self._queued_bytes

    def close(self) -> None:
        """Write what is queued, then finish the file (summary and footer); after a failed write,
        close the file as it is."""
        self._queue.put(_STOP)
        self._thread.join()
        if not self.failure:
            try:
                self.writer.close()
                return
            except OSError as exc:
                self._failed(exc)
        self.writer.abandon()
