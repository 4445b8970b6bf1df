"""The crane's CANopen devices, simulated on the plant side of the bus.

One absolute encoder node per actuated joint (EAM360-B style rotary, MSA501 style linear for the
telescope) and the PLC/valve node, each a canopen.LocalNode built from its EDS in
schemas/canopen/, on the bus the deployment configures ([can_bridge.bus] in config/sim.toml).

    from sim.can_devices import SimulatedCraneDevices
    devices = SimulatedCraneDevices(bus_settings)       # CanBusSettings, a dict of its fields, or None
    devices.update_positions({joint: value}, {joint: velocity})   # each plant tick, measured values
    targets = devices.setpoints()      # joint -> position target, or None before any setpoint arrived
    grapple = devices.grapple_command()  # 0 open, 1 close, 2 hold
    devices.valves_enabled             # False while the PLC holds (e-stop, fault, no master)
    devices.close()

Behaviour the plant sees (as a real PLC would do it):
- Encoders boot (boot-up message, heartbeat from 1017h) into PRE-OPERATIONAL and send their cyclic
  TPDO (every 6200h ms) only once the master has started them (NMT OPERATIONAL) and the plant has
  reported a position for their joint.
- setpoints() follows the PLC's latest committed RPDO set while the bridge enables the valves
  (2002h bit 0). It returns hold positions (the measured positions latched when the hold began)
  when the bridge disables the valves (e-stop, faults), when RPDO2 has not arrived within its
  deadline (1401h.5, 100 ms: the bridge died) or when the PLC is not OPERATIONAL.
- grapple_command() is HOLD (2) whenever setpoints() holds.
- The CAN bus runs in wall time (device timers are threads), whatever the plant's --speed: at
  --speed 5 the bridge still sends 100 sets per wall second (20 per sim second).
- The constructor applies $LOADER_CAN_CHANNEL / $LOADER_CAN_PORT over the settings given, so tests
  isolate the plant's bus the same way as the bridge's.
- Everything here runs on threads of the caller's process: anything that holds the GIL for tens
  of ms (rendering) delays the heartbeats and TPDOs, and the bridge reports a lost node after
  0.1 s without feedback.

Note for the plant (unchanged interface): added since the first version are `valves_enabled`,
`stats` (received_sets, missed_cycles, deadline_holds), and `power_off(joint)` / `power_on(joint)`
for fault injection.

Run alone (no plant) with a first-order joint model, for tests and benchmarks:
    python -m sim.can_devices --config config/sim.toml --tau 0.1
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import struct
import threading
import time
from collections import deque
from pathlib import Path
from typing import Mapping

import canopen

from canbus import GRAPPLE_HOLD, CanBusSettings, bus_settings, load_network, open_network
from canbus import network as netmap
from runtime.realtime import run_realtime

NMT_RESET_NODE, NMT_ENTER_PRE_OPERATIONAL = 0x81, 0x80


class _Encoder:
    def __init__(self, channel: netmap.EncoderChannel, node: canopen.LocalNode):
        self.channel = channel
        self.node = node
        self.tpdo = node.tpdo[1]
        # network.py checked the EDS mapping: [6004h position, 6030h.1 speed]
        self.position_var, self.speed_var = self.tpdo.map[0], self.tpdo.map[1]
        self.period_s = node.sdo[netmap.CYCLIC_TIMER].raw / 1000.0
        self.next_due = 0.0
        self.powered = True


class SimulatedCraneDevices:
    """The encoder nodes and the PLC node of the crane on one CAN bus (see module docstring)."""

    def __init__(self, bus: CanBusSettings | dict | None = None, network_map: str | Path | None = None):
        self.map = load_network(network_map) if network_map else load_network()
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._positions: dict[str, float] = {}
        self._velocities: dict[str, float] = {}
        self._targets: dict[str, float] | None = None
        self._held: dict[str, float] | None = None
        self._enabled = False
        self._grapple = GRAPPLE_HOLD
        self._last_commit = 0.0
        self._last_counter: int | None = None
        self._deadline_hold = False
        self.stats = {"received_sets": 0, "missed_cycles": 0, "deadline_holds": 0}
        self.commit_intervals: deque[float] = deque(maxlen=200_000)
        self.gap_times: deque[float] = deque(maxlen=10_000)  # wall time of each cycle-counter gap

        self.network = open_network(bus_settings(bus))
        self._encoders: dict[str, _Encoder] = {}
        for channel in self.map.encoders:
            node = canopen.LocalNode(channel.node_id, str(channel.eds))
            self.network.add_node(node)
            node.tpdo.read(from_od=True)
            encoder = _Encoder(channel, node)
            node.add_write_callback(self._on_encoder_write(encoder))
            self._encoders[channel.joint] = encoder

        self.plc = canopen.LocalNode(self.map.plc.node_id, str(self.map.plc.eds))
        self.network.add_node(self.plc)
        self.plc.rpdo.read(from_od=True)
        self._deadline_s = (self.plc.rpdo[2].event_timer or 0) / 1000.0
        self._rpdo_vars = {(v.index, v.subindex): v for m in (self.plc.rpdo[1], self.plc.rpdo[2]) for v in m.map}
        self.plc.add_read_callback(self._on_plc_read)
        self.plc.rpdo[2].add_callback(self._on_commit)

        for node in [e.node for e in self._encoders.values()] + [self.plc]:
            self._boot(node)
        self._thread = threading.Thread(target=self._run, name="can-devices", daemon=True)
        self._thread.start()

    # --- the plant's interface
    def update_positions(self, positions: Mapping[str, float], velocities: Mapping[str, float] | None = None) -> None:
        """Measured joint values (rad, m) and velocities (rad/s, m/s); other joints are ignored."""
        with self._lock:
            for joint, value in positions.items():
                if joint in self._encoders:
                    self._positions[joint] = float(value)
            for joint, value in (velocities or {}).items():
                if joint in self._encoders:
                    self._velocities[joint] = float(value)

    def setpoints(self) -> dict[str, float] | None:
        """Joint position targets the PLC is applying now (see the module docstring for holds)."""
        with self._lock:
            if self._targets is None:
                return None
            if self._holding_locked():
                return dict(self._latch_hold_locked())
            self._held = None
            return dict(self._targets)

    def grapple_command(self) -> int:
        with self._lock:
            if self._targets is None or self._holding_locked():
                return GRAPPLE_HOLD
            return self._grapple

    @property
    def valves_enabled(self) -> bool:
        """False while the PLC holds by locking the valves (e-stop, lost node, no master)."""
        with self._lock:
            return self._targets is not None and not self._holding_locked()

    def close(self) -> None:
        self._stopping.set()
        self._thread.join(timeout=2.0)
        for node in [e.node for e in self._encoders.values()] + [self.plc]:
            node.nmt.stop_heartbeat()
        self.network.disconnect()

    # --- fault injection (tests, evaluation): an encoder losing power or its cable
    def power_off(self, joint: str) -> None:
        encoder = self._encoders[joint]
        encoder.powered = False
        encoder.node.nmt.stop_heartbeat()

    def power_on(self, joint: str) -> None:
        encoder = self._encoders[joint]
        self._boot(encoder.node)  # a power cycle: boot-up message, PRE-OPERATIONAL, heartbeat
        encoder.powered = True

    # --- internals
    def _boot(self, node: canopen.LocalNode) -> None:
        node.nmt.send_command(NMT_RESET_NODE)  # sends the boot-up message
        node.nmt.send_command(NMT_ENTER_PRE_OPERATIONAL)  # starts the heartbeat from 1017h

    def _on_encoder_write(self, encoder: _Encoder):
        def on_write(index, subindex, od, data):
            if index == netmap.CYCLIC_TIMER:
                (ms,) = struct.unpack("<H", data)
                encoder.period_s = ms / 1000.0
        return on_write

    def _on_plc_read(self, index, subindex, od):
        counters = {netmap.RECEIVED_SETS: "received_sets", netmap.MISSED_CYCLES: "missed_cycles",
                    netmap.DEADLINE_HOLDS: "deadline_holds"}
        if index in counters:
            return self.stats[counters[index]]
        return None

    def _on_commit(self, commit_map) -> None:
        """RPDO2 arrived: apply RPDO1 + RPDO2 as one setpoint set (notifier thread)."""
        if self.plc.nmt.state != "OPERATIONAL" or self.plc.rpdo[1].timestamp is None:
            return  # PDOs are only processed in OPERATIONAL; a set needs both frames
        targets = {ch.joint: ch.setpoint_value(self._rpdo_vars[(netmap.SETPOINT, ch.setpoint_subindex)].raw)
                   for ch in self.map.encoders}
        grapple = self._rpdo_vars[(netmap.GRAPPLE, 0)].raw
        control = self._rpdo_vars[(netmap.CONTROL, 0)].raw
        counter = self._rpdo_vars[(netmap.CYCLE_COUNTER, 0)].raw
        now = time.monotonic()
        with self._lock:
            if self._last_counter is not None:
                gap = (counter - self._last_counter - 1) % 256
                if gap:
                    self.stats["missed_cycles"] += gap
                    self.gap_times.append(time.time())
                self.commit_intervals.append(now - self._last_commit)
            self._last_counter = counter
            self._last_commit = now
            self.stats["received_sets"] += 1
            self._deadline_hold = False
            self._targets = targets
            self._grapple = grapple if grapple in (0, 1, 2) else GRAPPLE_HOLD
            self._enabled = bool(control & netmap.CONTROL_VALVES_ENABLED)
            if not self._enabled:
                self._latch_hold_locked()

    def _holding_locked(self) -> bool:
        expired = (self._targets is not None and self._deadline_s > 0
                   and time.monotonic() - self._last_commit > self._deadline_s)
        if expired and not self._deadline_hold:
            self._deadline_hold = True
            self.stats["deadline_holds"] += 1
        return expired or not self._enabled or self.plc.nmt.state != "OPERATIONAL"

    def _latch_hold_locked(self) -> dict[str, float]:
        if self._held is None:
            self._held = {j: self._positions.get(j, (self._targets or {}).get(j, 0.0)) for j in self._encoders}
        return self._held

    def _run(self) -> None:
        """Cyclic encoder TPDOs (6200h) on one thread; heartbeats run on canopen's own timers."""
        start = time.monotonic()
        for encoder in self._encoders.values():
            encoder.next_due = start + encoder.period_s
        while not self._stopping.is_set():
            now = time.monotonic()
            for encoder in self._encoders.values():
                if now < encoder.next_due:
                    continue
                self._transmit(encoder)
                encoder.next_due += encoder.period_s
                if encoder.next_due < now:  # fell behind: skip, do not burst
                    encoder.next_due = now + encoder.period_s
            with self._lock:
                self._holding_locked()  # counts deadline holds even when the plant is not asking
            wake = min(e.next_due for e in self._encoders.values())
            self._stopping.wait(max(0.0, wake - time.monotonic()))

    def _transmit(self, encoder: _Encoder) -> None:
        joint = encoder.channel.joint
        with self._lock:
            position = self._positions.get(joint)
            velocity = self._velocities.get(joint, 0.0)
        if not encoder.powered or position is None or encoder.node.nmt.state != "OPERATIONAL":
            return
        encoder.position_var.raw = encoder.channel.counts_from_position(position)
        encoder.speed_var.raw = encoder.channel.raw_from_velocity(velocity)
        encoder.tpdo.transmit()


# --- standalone: the devices with a first-order joint model instead of the plant ----------------

def main(argv=None) -> None:
    from runtime import config as cfg

    parser = argparse.ArgumentParser(description="simulated crane CANopen devices with a first-order joint model")
    parser.add_argument("--config", help="deployment file ([can_bridge.bus] gives the bus)")
    parser.add_argument("--tau", type=float, default=0.1, help="joint time constant, s (0: joints jump to the target)")
    parser.add_argument("--rate", type=float, default=240.0, help="joint model rate, Hz")
    parser.add_argument("--initial", default="telescope=0.5", help="initial positions, joint=value,...")
    parser.add_argument("--stats-out", help="write the PLC's reception statistics here (JSON) on exit")
    parser.add_argument("--realtime-priority", type=int, default=0, help="SCHED_FIFO priority for this process (0: off)")
    args = parser.parse_args(argv)

    doc = cfg.load_file(args.config)
    bus = cfg.section(doc, "can_bridge.bus", CanBusSettings, str(cfg.config_path(args.config)))
    devices = SimulatedCraneDevices(bus)
    if args.realtime_priority:
        run_realtime(args.realtime_priority)
    positions = {j: 0.0 for j in devices.map.joints}
    for item in filter(None, args.initial.split(",")):
        joint, value = item.split("=")
        positions[joint.strip()] = float(value)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    dt = 1.0 / args.rate
    gain = 1.0 if args.tau <= 0 else 1.0 - math.exp(-dt / args.tau)
    devices.update_positions(positions)
    print("devices up", flush=True)
    next_t = time.monotonic()
    while not stop.is_set():
        targets = devices.setpoints()
        velocities = {}
        for joint, x in positions.items():
            target = x if targets is None else targets[joint]
            step = (target - x) * gain
            positions[joint] = x + step
            velocities[joint] = step / dt
        devices.update_positions(positions, velocities)
        next_t += dt
        stop.wait(max(0.0, next_t - time.monotonic()))
    if args.stats_out:
        intervals = sorted(devices.commit_intervals)
        Path(args.stats_out).write_text(json.dumps(
            {**devices.stats, "commit_intervals_s": intervals, "gap_times": list(devices.gap_times)}))
    devices.close()


if __name__ == "__main__":
    main()
