"""CAN bridge service: setpoints from Zenoh -> PLC over CANopen; encoders -> joint_states.

The control loop runs on wall time (a bus master's cycle), at control_rate_hz; setpoint ages
follow the service clock (sim or wall). Safety decisions are the pure `safety.step`; the cycle,
its timing and the node supervisor are bridge.py's Bridge; this shell wires keys and threads.
"""
from __future__ import annotations

import gc
import sys
import threading

from canbus import load_network, open_network
from crane.description import ACTUATED_JOINTS
from runtime import Service
from runtime.realtime import run_realtime
from schemas import codec

from .bridge import Bridge
from .master import CraneMaster
from .messages import fault, joint_state
from .settings import Settings


def _run_realtime(priority: int, log, thread_id: int | None = None) -> None:
    try:
        run_realtime(priority, thread_id)
    except OSError as exc:
        log.warning("real-time scheduling refused; running at normal priority", extra={"error": str(exc)})


def main(argv=None):
    svc = Service("can_bridge", Settings, argv)
    settings: Settings = svc.settings
    if settings.realtime_priority > 0:
        _run_realtime(settings.realtime_priority, svc.log)
    crane = load_network(settings.network_map) if settings.network_map else load_network()
    if set(crane.joints) != set(ACTUATED_JOINTS):
        raise SystemExit(f"network map joints {crane.joints} are not the crane's actuated joints {ACTUATED_JOINTS}")
    bus = settings.bus.with_env()
    network = open_network(bus)
    master = CraneMaster(network, crane, settings.encoder_cycle_ms, settings.heartbeat_ms)
    outs = {name: svc.publisher(name) for name in ("joint_states", "crane_faults")}

    def count_error() -> None:
        svc.counters.errors += 1

    bridge = Bridge(settings, crane, master, svc.clock.now, lambda key, msg: outs[key].put(msg), svc.log,
                    svc.stopping, count_error)
    # inline: a setpoint's age starts when it arrives, not when a worker thread gets to it
    svc.subscribe("joint_setpoints", bridge.on_setpoint, inline=True)
    svc.subscribe("grapple_command", bridge.on_grapple, inline=True)
    svc.subscribe("estop", bridge.on_estop, inline=True)

    def control_thread_priority() -> None:   # one above the process's other threads: it preempts them
        if settings.realtime_priority > 0:
            _run_realtime(settings.realtime_priority + 1, svc.log, threading.get_native_id())

    # the control thread waits for the GIL at most this long when another thread holds it (default 5 ms)
    sys.setswitchinterval(0.0005)
    # build the typestore and encoders now, not in the first control cycle
    codec.encode(joint_state(0.0, {j: 0.0 for j in crane.joints}, {}))
    codec.encode(fault(0.0, "", "", False))
    # a full collection over everything imported so far takes ~35 ms on this host: a missed cycle
    # every time it runs. Frozen objects are never scanned again; the loop's garbage still is.
    gc.collect()
    gc.freeze()
    svc.thread(lambda: bridge.control_loop(control_thread_priority), name="control")
    svc.thread(bridge.supervise, name="nmt-supervisor")
    svc.log.info("bus", extra={"interface": bus.interface, "channel": bus.channel, "port": bus.port,
                               "rate_hz": settings.control_rate_hz})
    try:
        svc.run()
    finally:
        network.disconnect()
        svc.log.info("cycle stats", extra=vars(bridge.stats))
