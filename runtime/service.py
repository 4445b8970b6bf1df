"""The shell every service runs in: session, typed keys, health, liveliness, clock, shutdown."""
from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, TypeVar

import zenoh

from schemas import codec, keys

from . import config as cfg
from .clock import SimClock, WallClock
from .logs import get_logger
from .session import declare_key_publisher, open_session

S = TypeVar("S")


@dataclasses.dataclass
class Counters:
    messages_in: int = 0
    messages_out: int = 0
    malformed: int = 0
    errors: int = 0
    dropped: int = 0
    last_processing_ms: float = 0.0


@dataclasses.dataclass(frozen=True)
class NoSettings:
    pass


class Publisher:
    """Puts one key's messages: typed (encoded through the key's message type) or raw CDR bytes."""

    def __init__(self, service: "Service", key: keys.Key, expr: str):
        self.key = key
        self.expr = expr
        self._service = service
        self._pub = declare_key_publisher(service.session, key, expr)

    def put(self, msg: Any) -> None:
        if msg.__msgtype__ != self.key.msgtype:
            raise TypeError(f"{self.key.name} carries {self.key.msgtype}, not {msg.__msgtype__}")
        # serialize_cdr returns a view of a fresh bytearray: hand zenoh that buffer, no copy
        self.put_raw(codec.encode(msg).obj)

    def put_raw(self, payload: bytes | bytearray) -> None:
        self._pub.put(payload)
        self._service.counters.messages_out += 1


class Subscription:
    """Received samples go to a bounded queue and a worker thread calls the handler.

    latest=True keeps only the newest sample (a slow consumer skips stale frames); otherwise
    samples queue up to `queue` deep and overflow is counted as dropped.
    """

    def __init__(self, service, key, expr, handler, *, raw, latest, queue, inline):
        self.key = key
        self._service = service
        self._handler = handler
        self._counted = not isinstance(handler, _Uncounted)
        self._raw = raw
        self._inline = inline
        self._queue: collections.deque = collections.deque(maxlen=1 if latest else None)
        self._limit = 1 if latest else queue
        self._latest = latest
        self._ready = threading.Condition()
        if not inline:
            self._worker = threading.Thread(target=self._work, name=f"sub:{key.name}", daemon=True)
            self._worker.start()
        self._sub = service.session.declare_subscriber(expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = (sample.payload.to_bytes(), str(sample.key_expr))
        if self._counted:
            self._service.counters.messages_in += 1
        if self._inline:
            self._service._handle(self.key, self._handler, item, self._raw)
            return
        with self._ready:
            if not self._latest and len(self._queue) >= self._limit:
                self._service.counters.dropped += 1
                return
            if self._latest and self._queue:
                self._service.counters.dropped += 1
            self._queue.append(item)
            self._ready.notify()

    def _work(self) -> None:
        stopping = self._service.stopping
        while not stopping.is_set():
            with self._ready:
                while not self._queue and not stopping.is_set():
                    self._ready.wait(0.1)
                if stopping.is_set():
                    return
                item = self._queue.popleft()
            self._service._handle(self.key, self._handler, item, self._raw)

    def wake(self) -> None:
        with self._ready:
            self._ready.notify_all()

    def join(self, timeout: float) -> None:
        """Wait for the handler in progress (if any) to return; the worker stops after it."""
        if not self._inline and self._worker is not threading.current_thread():
            self._worker.join(timeout)


def _settings_or_exit(name: str, settings_type: type, config_file):
    """The deployment file's document and the sections a service reads; a bad one ends the
    process with exit 2 and a message naming the setting and the file."""
    source = str(config_file)
    try:
        document = cfg.load_file(config_file)
        return (document, cfg.section(document, name, settings_type, source),
                cfg.section(document, "logging", cfg.LoggingSettings, source),
                cfg.zenoh_settings(document, source), cfg.section(document, "clock", cfg.ClockSettings, source))
    except cfg.ConfigError as exc:
        sys.stderr.write(f"{name}: refusing to start: {exc}\n")
        raise SystemExit(2) from None


def refuse_bad_settings(name: str, settings_type: type, argv: list[str] | None = None) -> None:
    """What Service does with a bad setting (exit 2, the setting and the file named), done before
    a service imports torch or scikit-learn: those take 3-4 s of CPU, spent on every refusal."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--config")
    args, _ = parser.parse_known_args(argv)
    _settings_or_exit(name, settings_type, cfg.config_path(args.config))


class Service:
    """One process of the stack.

        svc = Service("clustering", Settings, argv)
        out = svc.publisher("clusters")
        svc.subscribe("logs", lambda msg: out.put(...))
        svc.run()
    """

    def __init__(
        self,
        name: str,
        settings_type: type[S] = NoSettings,
        argv: list[str] | None = None,
        *,
        add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
    ):
        parser = argparse.ArgumentParser(prog=f"{name}", description=f"loader service {name}")
        parser.add_argument("--config", help=f"deployment file (default ${cfg.CONFIG_ENV} or config/sim.toml)")
        parser.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
        if add_arguments:
            add_arguments(parser)
        self.args = parser.parse_args(argv)
        self.name = name
        self.config_file = cfg.config_path(self.args.config)
        self.document, self.settings, logging_settings, self.zenoh_settings, clock_settings = \
            _settings_or_exit(name, settings_type, self.config_file)
        self.log = get_logger(name, self.args.log_level or logging_settings.level, logging_settings.format)

        self.counters = Counters()
        # what the health message's detail says (default: the dropped count); a service sets it
        # to report its own figures
        self.detail: Callable[[], str] | None = None
        self.stopping = threading.Event()
        self.started = time.monotonic()
        self.status = "starting"
        self._subscriptions: list[Subscription] = []
        self._threads: list[threading.Thread] = []
        self._closed = False
        self.exit_on_stall = False    # a signal asked the process to end: it must, even if closing blocks
        self._malformed_log: dict[str, tuple[float, int]] = {}
        # from here on the process must end however main ends (see _guard_exit)
        _guard_exit(self)

        if threading.current_thread() is threading.main_thread():
            # before the liveliness token: a SIGTERM from then on must stop the service cleanly
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: self.stop(by_signal=True))
        self.session = open_session(self.zenoh_settings)
        if clock_settings.source == "sim":
            self.clock: WallClock | SimClock = SimClock(self.stopping)
            self.subscribe("sim_clock", lambda m: self.clock.advance(m.clock.sec + m.clock.nanosec * 1e-9),
                           inline=True, count=False)
        else:
            self.clock = WallClock(self.stopping)
        self._health = self.session.declare_queryable(
            keys.lookup("health").format(service=name), self._on_health_query
        )

    # --- configuration shared between services (crane limits, cameras, ...)
    def section(self, name: str, settings_type: type[S]) -> S:
        try:
            return cfg.section(self.document, name, settings_type, str(self.config_file))
        except cfg.ConfigError as exc:
            sys.stderr.write(f"{self.name}: refusing to start: {exc}\n")
            self.close()
            raise SystemExit(2) from None

    # --- keys
    def _expr(self, key: keys.Key, fields: dict[str, str]) -> str:
        return key.format(**fields) if fields else key.expr

    def publisher(self, name: str, **fields: str) -> Publisher:
        key = keys.lookup(name)
        if key.kind != "topic":
            raise keys.UnknownKeyError(f"key {name!r} is a {key.kind}, not a topic")
        return Publisher(self, key, self._expr(key, fields))

    def subscribe(
        self,
        name: str,
        handler: Callable[..., Any],
        *,
        raw: bool = False,
        latest: bool = False,
        queue: int = 1024,
        inline: bool = False,
        count: bool = True,
        **fields: str,
    ) -> Subscription:
        """Call handler(msg) for each message on a key (raw=True: handler(payload_bytes, key_expr))."""
        key = keys.lookup(name)
        if key.kind != "topic":
            raise keys.UnknownKeyError(f"key {name!r} is a {key.kind}, not a topic")
        handle = handler if count else _Uncounted(handler)
        sub = Subscription(self, key, self._expr(key, fields), handle,
                           raw=raw, latest=latest, queue=queue, inline=inline)
        self._subscriptions.append(sub)
        return sub

    def _handle(self, key: keys.Key, handler, item: tuple[bytes, str], raw: bool) -> None:
        payload, expr = item
        counted = not isinstance(handler, _Uncounted)
        if raw:
            args: tuple = (payload, expr)
        else:
            try:
                args = (codec.decode(payload, key.msgtype),)
            except codec.DecodeError as exc:
                self.counters.malformed += 1
                self.warn_malformed("malformed payload", expr, str(exc), bytes=len(payload))
                return
        started = time.perf_counter()
        try:
            handler(*args)
        except MalformedMessage as exc:
            self.counters.malformed += 1
            self.warn_malformed("malformed message", expr, str(exc))
        except Exception:
            self.counters.errors += 1
            self.log.exception("handler failed", extra={"key": expr})
        finally:
            if counted:
                self.counters.last_processing_ms = (time.perf_counter() - started) * 1e3

    def warn_malformed(self, what: str, expr: str, error: str, **fields) -> None:
        """Log malformed input at most once a second per key, so a flood cannot drown the log."""
        now = time.monotonic()
        last, suppressed = self._malformed_log.get(expr, (0.0, 0))
        if now - last < 1.0:
            self._malformed_log[expr] = (last, suppressed + 1)
            return
        self._malformed_log[expr] = (now, 0)
        self.log.warning(what, extra={"key": expr, "error": error, "suppressed": suppressed, **fields})

    def query(self, name: str, timeout: float = 2.0, **fields: str) -> list[Any]:
        """Ask a queryable key; decoded replies (errors are skipped)."""
        key = keys.lookup(name)
        if key.kind != "queryable":
            raise keys.UnknownKeyError(f"key {name!r} is a {key.kind}, not a queryable")
        replies = []
        for reply in self.session.get(self._expr(key, fields), timeout=timeout):
            if reply.ok is not None:
                replies.append(codec.decode(reply.ok.payload.to_bytes(), key.msgtype))
        return replies

    # --- health
    def health_message(self) -> Any:
        c = self.counters
        return codec.msgtype("loader_msgs/msg/ServiceHealth")(
            header=codec.header(self.clock.now(), self.name),
            service=self.name,
            status=self.status,
            messages_in=c.messages_in,
            messages_out=c.messages_out,
            malformed=c.malformed,
            errors=c.errors,
            last_processing_ms=c.last_processing_ms,
            uptime_s=time.monotonic() - self.started,
            detail=self.detail() if self.detail is not None else f"dropped={c.dropped}",
        )

    def _on_health_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, codec.encode(self.health_message()).obj)

    # --- time
    def every(self, period_s: float, fn: Callable[[], Any], name: str = "timer") -> threading.Thread:
        """Call fn every period_s of the service clock (sim or wall), on its own thread.

        The next deadline is always within one period of the clock's present: a clock that went
        back (a plant restart, an NTP step) re-arms the timer instead of stalling it until the
        old time comes round again, and one that jumped forward skips ticks instead of bursting.
        """

        def loop() -> None:
            next_t = self.clock.now() + period_s
            while self.clock.sleep_until(next_t):
                now = self.clock.now()
                if now < next_t:  # woke early: the clock went back meanwhile
                    next_t = min(next_t, now + period_s)
                    continue
                try:
                    fn()
                except Exception:
                    self.counters.errors += 1
                    self.log.exception("timer failed", extra={"timer": name})
                now = self.clock.now()
                next_t += period_s
                if next_t < now - period_s:  # fell behind (or the clock jumped ahead): skip, don't burst
                    next_t = now + period_s
                elif next_t > now + period_s:  # the clock went back during fn: re-arm
                    next_t = now + period_s

        thread = threading.Thread(target=loop, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()
        return thread

    def thread(self, fn: Callable[[], Any], name: str = "worker") -> threading.Thread:
        """Run fn on a thread that the service joins at shutdown (fn should watch svc.stopping)."""
        thread = threading.Thread(target=fn, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()
        return thread

    # --- lifetime
    def run(self, until: Callable[[], bool] | None = None) -> None:
        """Serve until SIGINT/SIGTERM (or until() is true), then close cleanly."""
        self.status = "ok"
        # live only once every key is wired: whoever waits for the token can talk to us at once
        self._token = self.session.liveliness().declare_token(keys.lookup("alive").format(service=self.name))
        self.log.info("up", extra={"config": str(self.config_file), "clock": self.clock.source})
        try:
            while not self.stopping.wait(0.1):
                if until is not None and until():
                    break
        finally:
            self.close()

    def stop(self, by_signal: bool = False) -> None:
        self.exit_on_stall = self.exit_on_stall or by_signal
        self.status = "stopping"
        self.stopping.set()
        if isinstance(getattr(self, "clock", None), SimClock):  # no clock yet: __init__ failed early
            self.clock.wake()

    def close(self) -> None:
        if self._closed:
            return
        self.stop()
        self._closed = True
        # a signalled stop must end the process: once (of 5 loaded test runs) perception had not
        # exited 15 s after SIGTERM, inside the Zenoh session's close. Only the close is timed:
        # what main does after run() (the recorder finishing its file) is not cut short.
        closed = threading.Event()
        if self.exit_on_stall:
            threading.Thread(target=self._exit_if_stalled, args=(closed, CLOSE_GRACE_S), name="close-watchdog",
                             daemon=True).start()
        for sub in self._subscriptions:
            sub.wake()
        # a handler still running may be putting its outputs: let it finish before the session
        # closes under it (its put would raise "session closed", logged and counted as an error)
        deadline = time.monotonic() + 2.0
        for sub in self._subscriptions:
            sub.join(max(0.0, deadline - time.monotonic()))
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        # zenoh-python hangs at exit if a session with callback subscribers is left open
        session = getattr(self, "session", None)  # None: __init__ failed before opening it
        if session is not None:
            session.close()
        closed.set()
        self.log.info("stopped", extra=dataclasses.asdict(self.counters))

    def _exit_if_stalled(self, closed: threading.Event, delay: float) -> None:
        if not closed.wait(delay):
            self.log.error("shutdown stalled, exiting", extra={"after_s": delay})
            _exit_after(0.0, 0)

    def _fail(self, error: str) -> None:
        """An exception escaped main: close the session and make sure the process ends with 1."""
        self.status = "failed"
        self.log.error("failed, exiting", extra={"error": error})
        # if closing or the interpreter's exit should block anyway, still exit within seconds
        threading.Thread(target=_exit_after, args=(EXIT_GRACE_S, 1), name="exit-watchdog", daemon=True).start()
        self.close()

    def __enter__(self) -> "Service":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


EXIT_GRACE_S = 5.0  # most seconds a failed service may take to exit once main has raised
CLOSE_GRACE_S = 8.0  # most seconds a stopping service may take to close before it exits anyway


def _exit_after(delay: float, code: int) -> None:
    time.sleep(delay)
    for stream in (sys.stderr, sys.stdout):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - exiting anyway
            pass
    os._exit(code)


def _guard_exit(service: Service) -> None:
    """Make a process whose main fails after building `service` exit at once, not hang.

    zenoh-python runs every callback (subscribers, queryables, liveliness) on a non-daemon thread
    that lives as long as the session, and the interpreter's exit joins non-daemon threads: a main
    that raised, or returned or called sys.exit without run(), left a process that was neither
    live nor gone, so neither the launcher nor compose restarted it. Two hooks close the session:
    - sys.excepthook (main thread only): an uncaught exception is printed as usual, logged, the
      service closed, and the process exits 1 (within EXIT_GRACE_S even if closing blocks);
    - a threading atexit hook, which runs before non-daemon threads are joined: a main that ended
      any other way (SystemExit, a plain return) closes the service and exits with its own code.
    """
    if threading.current_thread() is threading.main_thread():
        previous = sys.excepthook

        def excepthook(exc_type, exc, tb) -> None:
            previous(exc_type, exc, tb)
            if not service._closed:
                service._fail(f"{exc_type.__name__}: {exc}")

        sys.excepthook = excepthook
    try:
        threading._register_atexit(service.close)  # type: ignore[attr-defined]
    except (AttributeError, RuntimeError):  # another Python, or already shutting down
        pass


class MalformedMessage(ValueError):
    """Raise from a handler when a message decodes but its content is unusable (counted as malformed)."""


class _Uncounted:
    def __init__(self, fn):
        self.fn = fn

    def __call__(self, *args):
        return self.fn(*args)
