"""Publishing a recording back onto Zenoh, at recorded speed or as fast as possible."""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable

import zenoh

from schemas import keys

from ..session import declare_key_publisher

from .reading import Recorded


@dataclass
class ReplayStats:
    published: int = 0
    skipped: int = 0       # topics not in the key table (refused, like any unknown key)
    duration_s: float = 0.0


def wait_for_subscribers(publishers: Iterable[zenoh.Publisher], timeout: float) -> bool:
    """Zenoh drops puts that have no route yet: wait until every publisher has a subscriber."""
    deadline = time.monotonic() + timeout
    pending = list(publishers)
    while pending and time.monotonic() < deadline:
        pending = [p for p in pending if not p.matching_status.matching]
        if pending:
            time.sleep(0.02)
    return not pending


def replay(session: zenoh.Session, messages: Iterable[Recorded], *, speed: float | None = 1.0,
           wait_s: float = 2.0, on_message: Callable[[Recorded], None] | None = None) -> ReplayStats:
    """Put each recorded payload on its key. speed=None: as fast as possible; else log-time
    intervals divided by speed. Messages are read up front so that timing is not disturbed by I/O."""
    messages = list(messages)
    stats = ReplayStats()
    publishers: dict[str, zenoh.Publisher] = {}
    for m in messages:
        if m.topic in publishers:
            continue
        try:
            key = keys.by_expr(m.topic)
        except keys.UnknownKeyError:
            continue
        if key.kind == "topic":
            publishers[m.topic] = declare_key_publisher(session, key, m.topic)
    wait_for_subscribers(publishers.values(), wait_s)
    started = time.monotonic()
    first = messages[0].log_time if messages else 0
    for m in messages:
        pub = publishers.get(m.topic)
        if pub is None:
            stats.skipped += 1
            continue
        if speed:
            delay = started + (m.log_time - first) / 1e9 / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        pub.put(m.data)
        stats.published += 1
        if on_message:
            on_message(m)
    stats.duration_s = time.monotonic() - started
    for pub in publishers.values():
        pub.undeclare()
    return stats
