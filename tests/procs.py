"""Starting services as real processes in tests, and a test-side Zenoh session."""
from __future__ import annotations

import contextlib
import os
import queue
import subprocess
import sys
import tempfile
import time
from pathlib import Path


from runtime import config as cfg
from runtime.client import TypedPublisher, typed_pub, typed_sub  # noqa: F401 (the tests' harness)
from runtime.health import health
from runtime.processes import terminate
from runtime.session import open_session
from schemas import keys

ROOT = Path(__file__).resolve().parent.parent


def session():
    """A Zenoh session like a service's (same namespace from the environment)."""
    doc = cfg.load_file()
    return open_session(cfg.zenoh_settings(doc, "test"))


def wait_alive(zsession, service: str, timeout: float = 20.0, proc=None) -> None:
    expr = keys.lookup("alive").format(service=service)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{service} exited with {proc.returncode} before it was live")
        replies = list(zsession.liveliness().get(expr, timeout=0.5))
        if any(r.ok is not None for r in replies):
            return
        time.sleep(0.1)
    raise TimeoutError(f"{service} was not live within {timeout} s")


@contextlib.contextmanager
def running(module: str, *args: str, service: str | None = None, zsession=None,
            timeout: float = 30.0, env: dict | None = None, check_exit: bool = True):
    """Run `python -m module args...` until the block ends; it must stop cleanly on SIGTERM."""
    service = service or module.rsplit(".", 1)[-1]
    full_env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", **(env or {}))
    # output to a file, not a pipe: a chatty process must never block on a full pipe
    log = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen([sys.executable, "-m", module, *args], cwd=ROOT, env=full_env,
                            stdout=log, stderr=subprocess.STDOUT, text=True)
    own = zsession is None
    zsession = zsession or session()
    try:
        wait_alive(zsession, service, timeout, proc)
        yield proc
    finally:
        if own:
            zsession.close()
        if not terminate(proc):
            raise AssertionError(f"{module} did not stop within 15 s of SIGTERM")
        log.seek(0)
        output = log.read()
        log.close()
        proc.output = output
        if check_exit and proc.returncode != 0:
            raise AssertionError(f"{module} exited with {proc.returncode}:\n{output[-4000:]}")


def query_health(zsession, service: str, timeout: float = 2.0):
    return health(zsession, service, timeout)


def health_when(zsession, service: str, predicate, timeout: float = 10.0):
    """Poll a service's health until predicate(health) holds; fail loudly with the last one."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = query_health(zsession, service)
        if last is not None and predicate(last):
            return last
        time.sleep(0.1)
    raise AssertionError(f"{service} health never matched within {timeout:.0f} s; last: {last}")


def next_of(inbox: queue.Queue, pred=lambda m: True, timeout: float = 10.0, what: str = "a message"):
    """The next message from inbox that pred accepts; fail loudly after timeout seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            msg = inbox.get(timeout=0.1)
        except queue.Empty:
            continue
        if pred(msg):
            return msg
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def set_in_config(path: Path, section: str, *lines: str) -> None:
    """Put setting lines into `[section]` of a deployment file (the section added if missing)."""
    text = Path(path).read_text()
    header = f"[{section}]\n"
    if header in text:
        text = text.replace(header, header + "".join(line + "\n" for line in lines), 1)
    else:
        text = text.rstrip("\n") + "\n\n" + header + "".join(line + "\n" for line in lines)
    Path(path).write_text(text)
