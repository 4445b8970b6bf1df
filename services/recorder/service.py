"""Recorder service: every recorded key of the key table to MCAP (ros2msg schemas, cdr payloads).

One wildcard subscriber on loader/** sees every key (so a key that is not in the table is noticed
and counted); the table decides what is recorded. SIGTERM finishes the file with its footer.
A failed write (a full disk) stops the recorder: it logs why and exits 1, so that whatever
supervises it sees a recorder that does not record (the file is left for `recover`).
"""
from __future__ import annotations

import signal
import sys

from runtime import Service

from .recorder import Recorder
from .settings import Settings


def health_detail(recorder: Recorder) -> str:
    c, w = recorder.counts, recorder.writer
    return (f"dropped={c.dropped} ignored={c.ignored} unrecorded={c.unrecorded} "
            f"written={c.written} write_errors={c.write_errors} files={len(w.files)} "
            f"queued_bytes={recorder.queued_bytes} open_chunk_bytes={w.current.open_chunk_bytes} "
            f"file={w.current.path}")


def _arguments(parser):
    parser.add_argument("--directory", help="output directory (default: [recorder] directory)")


def main(argv=None):
    svc = Service("recorder", Settings, argv, add_arguments=_arguments)
    # past a file size limit (ulimit -f) a write fails with EFBIG, like a full disk's ENOSPC,
    # instead of the default SIGXFSZ killing the process with the file torn and nothing logged
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    def stop_recording(why: str) -> None:
        svc.stop()
        svc.status = "failed"

    try:
        recorder = Recorder(svc.settings, svc.args.directory or svc.settings.directory, svc.log,
                            on_failure=stop_recording)
    except OSError as exc:
        svc.log.error("cannot record", extra={"error": str(exc)})
        svc.close()
        raise SystemExit(2) from None
    svc.detail = lambda: health_detail(recorder)

    def on_sample(sample):
        recorder.on_sample(str(sample.key_expr), sample.payload.to_bytes)
        svc.counters.messages_in = recorder.counts.received
        svc.counters.dropped = recorder.counts.dropped

    svc.session.declare_subscriber("loader/**", on_sample)
    svc.log.info("recording", extra={"file": str(recorder.writer.current.path)})
    try:
        svc.run()
    finally:
        recorder.close()   # the session is closed: nothing more arrives; drain and finish
        c = recorder.counts
        svc.log.info("recording finished", extra={
            "files": [str(f) for f in recorder.writer.files], "written": c.written,
            "dropped": c.dropped, "ignored": c.ignored, "write_errors": c.write_errors})
    if recorder.failure:
        sys.stderr.write(f"recorder: stopped: {recorder.failure}\n")
        raise SystemExit(1)
