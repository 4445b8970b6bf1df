"""Stopping a child process the way the stack expects: SIGTERM, then SIGKILL after a grace period."""
from __future__ import annotations

import signal
import subprocess


def terminate(proc: subprocess.Popen, grace: float = 15.0) -> bool:
    """Stop proc; True if it ended on SIGTERM within `grace` seconds (or had already ended)."""
    if proc.poll() is not None:
        return True
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=grace)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return False
