"""Opening the CAN bus from configuration, for both sides (the bridge and the simulated devices).

udp_multicast carries CAN frames between processes on one host (the simulation; vcan is not
available in this kernel); socketcan is a real interface on the crane; virtual is in-process only.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import threading
import time
from typing import Literal

import can
import canopen

ENV_OVERRIDES = {"LOADER_CAN_INTERFACE": "interface", "LOADER_CAN_CHANNEL": "channel",
                 "LOADER_CAN_PORT": "port"}


@dataclasses.dataclass(frozen=True)
class CanBusSettings:
    # udp_multicast (processes on this host), socketcan (a real CAN interface), virtual (in-process).
    interface: Literal["udp_multicast", "socketcan", "virtual"] = "udp_multicast"
    # Multicast group (udp_multicast), interface name such as "can0" (socketcan), or a channel name.
    channel: str = "239.74.163.1"
    # UDP port of the multicast group (udp_multicast only).
    port: int = 43113

    def with_env(self) -> "CanBusSettings":
        """$LOADER_CAN_INTERFACE/CHANNEL/PORT override the file (tests isolate their bus this way)."""
        values = {}
        for env, name in ENV_OVERRIDES.items():
            if env in os.environ:
                values[name] = int(os.environ[env]) if name == "port" else os.environ[env]
        return dataclasses.replace(self, **values)


def isolated_env(name: str) -> dict[str, str]:
    """$LOADER_CAN_CHANNEL and $LOADER_CAN_PORT of a udp_multicast bus of `name`'s own: multicast
    is not namespaced, so two stacks (or tests) on one group and port would drive each other's crane."""
    seed = int(hashlib.sha1(name.encode()).hexdigest(), 16)
    return {"LOADER_CAN_CHANNEL": f"239.76.{1 + seed % 254}.{1 + (seed >> 8) % 254}",
            "LOADER_CAN_PORT": str(30000 + (seed >> 16) % 30000)}


def bus_settings(value: CanBusSettings | dict | None) -> CanBusSettings:
    """Settings from a CanBusSettings, a dict of its fields, or None (defaults); env overrides apply."""
    if value is None:
        value = CanBusSettings()
    elif isinstance(value, dict):
        unknown = set(value) - {f.name for f in dataclasses.fields(CanBusSettings)}
        if unknown:
            raise ValueError(f"CAN bus settings: unknown setting {sorted(unknown)[0]!r}")
        value = CanBusSettings(**value)
    return value.with_env()


class OwnFrameFilter(can.BusABC):
    """Drops received frames whose CAN id this process has sent.

    udp_multicast delivers every frame to its sender too. In CANopen each COB-ID has exactly one
    producer, so a frame with an id we produce can only be our own echo.
    """

    def __init__(self, inner: can.BusABC):
        self._inner = inner
        self._sent_ids: set[int] = set()
        self._lock = threading.Lock()
        super().__init__(channel=inner.channel_info)
        self.channel_info = f"{inner.channel_info} (own frames filtered)"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            self._sent_ids.add(msg.arbitration_id)
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._inner.recv(remaining)
            if msg is None:
                return None, False
            if msg.arbitration_id not in self._sent_ids:
                return msg, False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()


def open_bus(settings: CanBusSettings) -> can.BusABC:
    if settings.interface == "udp_multicast":
        inner = can.Bus(interface="udp_multicast", channel=settings.channel, port=settings.port, fd=False)
    else:
        inner = can.Bus(interface=settings.interface, channel=settings.channel)
    return OwnFrameFilter(inner)


def open_network(settings: CanBusSettings) -> canopen.Network:
    """A connected canopen.Network on the configured bus (call network.disconnect() to close)."""
    network = canopen.Network(open_bus(settings))
    network.NOTIFIER_CYCLE = 0.1  # the receive thread's poll: how long disconnect() may wait for it
    network.connect()
    return network
