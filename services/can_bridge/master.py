"""The CANopen master side of the bridge, on the canopen package: NMT, SDO set-up, PDOs.

One RemoteNode per encoder (TPDO consumer, heartbeat consumer) and one for the PLC (RPDO
producer). A node that boots, or that this master has not yet set up, is configured over SDO
(6200h cyclic timer, 1017h heartbeat time, its scaling checked against the network map) and
started with NMT; a node that reboots later is set up again.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping

import canopen

from canbus import CraneNetwork
from canbus import network as netmap

PLC = "plc"
NMT_BOOTUP, NMT_STOPPED, NMT_PRE_OPERATIONAL = 0, 4, 127


@dataclass(frozen=True)
class Feedback:
    position: float   # rad or m
    velocity: float   # rad/s or m/s
    received: float   # time.monotonic() when the TPDO arrived


class ScalingMismatch(RuntimeError):
    """A node's scaling objects disagree with the network map; it is not started."""


class CraneMaster:
    def __init__(self, network: canopen.Network, crane: CraneNetwork, encoder_cycle_ms: int, heartbeat_ms: int):
        self.crane = crane
        self.started = time.monotonic()
        self._cycle_ms = encoder_cycle_ms
        self._heartbeat_ms = heartbeat_ms
        self._lock = threading.Lock()
        self._feedback: dict[str, Feedback] = {}
        self._heartbeat: dict[str, float | None] = {}
        self._needs_setup: set[str] = set()
        self._set_up_at: dict[str, float] = {}
        self.setup_errors: dict[str, str] = {}  # node -> why it was not started
        self.nodes: dict[str, canopen.RemoteNode] = {}
        # called (notifier thread) with the feedback of the expected joints each time all of them
        # have sent a new TPDO: joint_states go out as soon as a set is complete
        self.on_feedback_set: Callable[[dict[str, Feedback]], None] | None = None
        self._expected: tuple[str, ...] = ()
        self._fresh: set[str] = set()

        for ch in crane.encoders:
            node = canopen.RemoteNode(ch.node_id, str(ch.eds))
            network.add_node(node)
            node.tpdo.read(from_od=True)  # the map is the EDS default, checked by network.py
            node.tpdo[1].add_callback(self._on_tpdo(ch))
            self._watch(ch.joint, node)
        plc = canopen.RemoteNode(crane.plc.node_id, str(crane.plc.eds))
        network.add_node(plc)
        plc.rpdo.read(from_od=True)
        self._watch(PLC, plc)
        self._plc = plc
        self._rpdo_vars = {(v.index, v.subindex): v for m in (plc.rpdo[1], plc.rpdo[2]) for v in m.map}

    def _watch(self, name: str, node: canopen.RemoteNode) -> None:
        self.nodes[name] = node
        self._heartbeat[name] = None

        def on_heartbeat(state: int) -> None:  # notifier thread: record only
            now = time.monotonic()
            with self._lock:
                first = self._heartbeat[name] is None
                self._heartbeat[name] = now
                # a heartbeat sent before our NMT start arrived still says PRE-OPERATIONAL
                settled = now - self._set_up_at.get(name, -1e9) > 3 * self._heartbeat_ms / 1000.0
                if first or state == NMT_BOOTUP or (settled and state in (NMT_PRE_OPERATIONAL, NMT_STOPPED)):
                    self._needs_setup.add(name)

        node.nmt.add_heartbeat_callback(on_heartbeat)

    def _on_tpdo(self, ch: netmap.EncoderChannel):
        def on_tpdo(pdo_map) -> None:
            position = ch.position_from_counts(pdo_map.map[0].raw)
            velocity = ch.velocity_from_raw(pdo_map.map[1].raw)
            complete = None
            with self._lock:
                self._feedback[ch.joint] = Feedback(position, velocity, time.monotonic())
                self._fresh.add(ch.joint)
                if self._expected and self._fresh.issuperset(self._expected):
                    complete = {j: self._feedback[j] for j in self._expected}
                    self._fresh.clear()
            if complete and self.on_feedback_set is not None:
                self.on_feedback_set(complete)
        return on_tpdo

    def expect(self, joints: tuple[str, ...]) -> None:
        """The joints whose TPDOs make a complete set (the live ones, in publishing order)."""
        with self._lock:
            self._expected = tuple(joints)

    # --- read by the control loop
    def feedback(self) -> dict[str, Feedback]:
        with self._lock:
            return dict(self._feedback)

    def heartbeats(self) -> dict[str, float | None]:
        with self._lock:
            return dict(self._heartbeat)

    # --- sent by the control loop
    def send(self, positions: Mapping[str, float], valves_enabled: bool, grapple: int, counter: int) -> None:
        """One RPDO set to the PLC: RPDO1 (setpoints 1-4), then RPDO2 (the rest), which commits it."""
        for ch in self.crane.encoders:
            self._rpdo_vars[(netmap.SETPOINT, ch.setpoint_subindex)].raw = ch.setpoint_raw(positions[ch.joint])
        self._rpdo_vars[(netmap.GRAPPLE, 0)].raw = grapple
        self._rpdo_vars[(netmap.CONTROL, 0)].raw = netmap.CONTROL_VALVES_ENABLED if valves_enabled else 0
        self._rpdo_vars[(netmap.CYCLE_COUNTER, 0)].raw = counter % 256
        self._plc.rpdo[1].transmit()
        self._plc.rpdo[2].transmit()

    # --- set-up (its own thread: SDO calls block, and their answers come through the notifier)
    def pending_setup(self) -> list[str]:
        with self._lock:
            return sorted(self._needs_setup)

    def set_up(self, name: str) -> None:
        """Configure one node over SDO and start it (NMT). Raises on SDO errors or bad scaling."""
        node = self.nodes[name]
        with self._lock:
            self._needs_setup.discard(name)
        try:
            node.sdo[netmap.HEARTBEAT_TIME].raw = self._heartbeat_ms
            if name != PLC:
                self._check_scaling(self.crane.encoder(name), node)
                node.sdo[netmap.CYCLIC_TIMER].raw = self._cycle_ms
        except ScalingMismatch as exc:
            self.setup_errors[name] = str(exc)
            raise
        except Exception:
            with self._lock:
                self._needs_setup.add(name)  # try again later
            raise
        self.setup_errors.pop(name, None)
        node.nmt.state = "OPERATIONAL"
        with self._lock:
            self._set_up_at[name] = time.monotonic()

    @staticmethod
    def _check_scaling(ch: netmap.EncoderChannel, node: canopen.RemoteNode) -> None:
        if ch.kind == "rotary":
            steps = node.sdo[netmap.STEPS_PER_REV].raw
            if steps != ch.steps_per_rev:
                raise ScalingMismatch(f"{ch.joint}: 6001h is {steps} steps/rev, the map says {ch.steps_per_rev}")
        else:
            nm = node.sdo[netmap.LINEAR_STEP][1].raw
            if nm != round(ch.position_step_m * 1e9):
                raise ScalingMismatch(f"{ch.joint}: 6005h.1 is {nm} nm, the map says {ch.position_step_m} m")
