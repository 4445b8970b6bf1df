"""One harness client of the stack's keys, for the simulation's evaluations, benchmarks, tests and
replay: typed publishers and subscribers by key name, and a listener that keeps each key's
latest message and queues chosen ones."""
from __future__ import annotations

import queue
import threading
import time

import zenoh

from schemas import codec, keys

from .session import declare_key_publisher


def typed_sub(zsession, name: str, **fields):
    """Subscribe to a key; returns (subscriber, queue of decoded messages)."""
    key = keys.lookup(name)
    inbox: queue.Queue = queue.Queue()
    sub = zsession.declare_subscriber(
        key.format(**fields) if fields else key.expr,
        lambda s: inbox.put(codec.decode(s.payload.to_bytes(), key.msgtype)),
    )
    return sub, inbox


class TypedPublisher:
    """Puts one key's typed messages: `send(msg)`; `send.wait_matched()` waits for a subscriber's route."""

    def __init__(self, zsession, name: str, **fields):
        key = keys.lookup(name)
        # a harness wants every message delivered, even on a loaded host
        self.publisher = zsession.declare_publisher(key.format(**fields) if fields else key.expr,
                                                    congestion_control=zenoh.CongestionControl.BLOCK)

    def __call__(self, msg) -> None:
        self.publisher.put(codec.encode(msg).obj)

    def wait_matched(self, timeout: float = 10.0) -> "TypedPublisher":
        """Block until a subscriber's route to this publisher exists (puts before that are lost)."""
        deadline = time.monotonic() + timeout
        while not self.publisher.matching_status.matching:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no subscriber for {self.publisher.key_expr} within {timeout} s")
            time.sleep(0.02)
        return self


def typed_pub(zsession, name: str, **fields) -> TypedPublisher:
    return TypedPublisher(zsession, name, **fields)


class Listener:
    """Latest message per key and queues of chosen keys, over the stack's session."""

    def __init__(self, zsession, latest=(), queued=()):
        self.latest: dict[str, object] = {}
        self.queues = {name: queue.Queue() for name in queued}
        self.lock = threading.Lock()
        self._subs = []
        for name in set(latest) | set(queued):
            key = keys.lookup(name)
            self._subs.append(zsession.declare_subscriber(key.expr, self._handler(name, key.msgtype)))
        self._pubs = {}
        self._zs = zsession

    def _handler(self, name, msgtype):
        def handle(sample):
            msg = codec.decode(sample.payload.to_bytes(), msgtype)
            with self.lock:
                self.latest[name] = msg
            if name in self.queues:
                self.queues[name].put(msg)
        return handle

    def put(self, name, msg) -> None:
        if name not in self._pubs:
            self._pubs[name] = declare_key_publisher(self._zs, keys.lookup(name))
        self._pubs[name].put(codec.encode(msg).obj)

    def get(self, name):
        with self.lock:
            return self.latest.get(name)

    def drain(self, name) -> None:
        q = self.queues[name]
        while not q.empty():
            q.get_nowait()

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p.undeclare()


def sim_time(listener: Listener) -> float:
    """The plant's clock as the listener last heard it (it must listen to sim_clock), s."""
    clock = listener.get("sim_clock")
    return codec.seconds(clock.clock) if clock else 0.0
