"""Which keys become Foxglove channels, and forwarding raw CDR payloads onto them."""
from __future__ import annotations

import time
from dataclasses import dataclass

import foxglove

from runtime.recording import matches
from schemas import codec, keys


@dataclass(frozen=True)
class ChannelSpec:
    topic: str          # the key expression, as in recordings, so one layout serves both
    schema_name: str    # pkg/msg/Name
    schema_text: str    # ros2msg definition with its dependencies


def channel_specs(filters: list[str]) -> list[ChannelSpec]:
    """One channel per recorded topic key of the table that matches the filters."""
    return [ChannelSpec(k.expr, k.msgtype, codec.schema_text(k.msgtype))
            for k in keys.recorded_keys() if "{" not in k.expr and matches(k.expr, filters)]


class Bridge:
    def __init__(self, specs: list[ChannelSpec], context: foxglove.Context | None = None):
        self.channels = {
            s.topic: foxglove.Channel(s.topic, message_encoding="cdr", context=context,
                                      schema=foxglove.Schema(name=s.schema_name, encoding="ros2msg",
                                                             data=s.schema_text.encode()))
            for s in specs}
        self.forwarded = 0
        self.unwatched = 0    # arrived while no client was subscribed to the channel
        self.other = 0        # keys without a channel

    def forward(self, topic: str, payload_fn) -> None:
        """Zenoh thread: log the payload (bytes from payload_fn()) if a client subscribed to it."""
        channel = self.channels.get(topic)
        if channel is None:
            self.other += 1
        elif not channel.has_sinks():
            self.unwatched += 1
        else:
            channel.log(payload_fn(), log_time=time.time_ns())
            self.forwarded += 1
