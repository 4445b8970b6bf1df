"""CAN bridge service: setpoints from Zenoh -> PLC over CANopen; encoders -> joint_states.

The control loop runs on wall time (a bus master's cycle), at control_rate_hz; setpoint ages
follow the service clock (sim or wall). Safety decisions are the pure `safety.step`.
"""
from __future__ import annotations

import gc
import sys
import threading
import time
from dataclasses import dataclass, field

import can

from crane.description import ACTUATED_JOINTS, ALL_JOINTS, JOINT_LIMITS
from runtime import MalformedMessage, Service
from schemas import codec
from canbus import GRAPPLE_HOLD, load_network, open_network
from runtime.realtime import run_realtime

from . import safety
from .master import CraneMaster
from .messages import fault, joint_state, setpoint_positions
from .settings import Settings


@dataclass
class Inbox:
    """What the Zenoh handlers leave for the control loop."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    setpoint: safety.Setpoint | None = None
    bad_setpoint: str = ""
    grapple: int = GRAPPLE_HOLD
    estop: bool = False


@dataclass
class CycleStats:
    cycles: int = 0
    late: int = 0
    missed: int = 0
    max_lateness_s: float = 0.0
    max_cycle_s: float = 0.0   # the longest a cycle's own work took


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
    safety_settings = safety.SafetySettings(
        joints=crane.joints, limits={j: JOINT_LIMITS[j] for j in crane.joints},
        setpoint_timeout_s=settings.setpoint_timeout_s, max_jump=settings.max_setpoint_jump)
    bus = settings.bus.with_env()
    network = open_network(bus)
    master = CraneMaster(network, crane, settings.encoder_cycle_ms, settings.heartbeat_ms)
    states_out = svc.publisher("joint_states")
    faults_out = svc.publisher("crane_faults")
    inbox = Inbox()
    stats = CycleStats()

    def on_setpoint(msg):
        try:
            positions = setpoint_positions(msg, crane.joints, ALL_JOINTS)
        except ValueError as exc:
            with inbox.lock:
                inbox.bad_setpoint = str(exc)
            raise MalformedMessage(f"setpoint refused: {exc}") from None
        with inbox.lock:
            inbox.setpoint = safety.Setpoint(positions, svc.clock.now())
            inbox.bad_setpoint = ""

    def on_grapple(msg):
        if msg.command not in (0, 1, 2):
            raise MalformedMessage(f"grapple command {msg.command} is not OPEN(0), CLOSE(1) or HOLD(2)")
        with inbox.lock:
            inbox.grapple = msg.command

    def on_estop(msg):
        with inbox.lock:
            inbox.estop = bool(msg.engaged)
        svc.log.warning("e-stop " + ("engaged" if msg.engaged else "reset"), extra={"reason": msg.reason})

    # inline: a setpoint's age starts when it arrives, not when a worker thread gets to it
    svc.subscribe("joint_setpoints", on_setpoint, inline=True)
    svc.subscribe("grapple_command", on_grapple, inline=True)
    svc.subscribe("estop", on_estop, inline=True)

    state = safety.SafetyState()
    period = 1.0 / settings.control_rate_hz
    last_states = [0.0]  # monotonic time joint_states last went out
    bus_error = [""]     # why the last send failed ("" while sending works)

    def publish_states(feedback) -> None:
        if svc.stopping.is_set():  # the session closes before the CAN notifier stops
            return
        states_out.put(joint_state(svc.clock.now(), {j: f.position for j, f in feedback.items()},
                                   {j: f.velocity for j, f in feedback.items()}))
        last_states[0] = time.monotonic()

    # joint_states go out when every live encoder has sent a new TPDO (lowest latency); the control
    # cycle sends them itself only if no complete set came for 1.5 periods
    master.on_feedback_set = publish_states

    def cycle(counter: int) -> None:
        nonlocal state
        feedback = master.feedback()
        mono = time.monotonic()
        lost = safety.lost_nodes(
            master.heartbeats(), {j: f.received for j, f in feedback.items()}, mono, master.started,
            settings.heartbeat_timeout_s, settings.feedback_timeout_s)
        live = tuple(j for j in crane.joints if j in feedback and j not in lost)
        master.expect(live)
        measured = {j: feedback[j].position for j in live}
        now = svc.clock.now()
        with inbox.lock:
            inputs = safety.CycleInputs(now=now, measured=measured, lost=lost, setpoint=inbox.setpoint,
                                        grapple=inbox.grapple, estop=inbox.estop, bad_setpoint=inbox.bad_setpoint)
        previous = state.mode
        state, command, events = safety.step(state, inputs, safety_settings)
        if command.positions is not None:
            try:
                master.send(command.positions, command.valves_enabled, command.grapple, counter)
            except can.CanError as exc:
                if not bus_error[0]:
                    faults_out.put(fault(now, "bus_error", f"sending to the PLC failed: {exc}", True))
                bus_error[0] = str(exc) or type(exc).__name__
            else:
                if bus_error[0]:
                    faults_out.put(fault(now, "bus_error", f"cleared: {bus_error[0]}", False))
                bus_error[0] = ""
        if live and time.monotonic() - last_states[0] > 1.5 * period:
            publish_states({j: feedback[j] for j in live})
        for event in events:
            faults_out.put(fault(now, event.code, event.detail, event.active, event.subject))
            svc.log.warning("fault", extra={"code": event.code, "detail": event.detail, "active": event.active})
        if command.mode != previous:
            svc.log.info("mode", extra={"from": previous, "to": command.mode})

    def control_loop() -> None:
        if settings.realtime_priority > 0:  # one above the process's other threads: it preempts them
            _run_realtime(settings.realtime_priority + 1, svc.log, threading.get_native_id())
        late_after = settings.late_fraction * period
        slot = 0
        next_t = time.monotonic()
        while not svc.stopping.is_set():
            slot += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0 and svc.stopping.wait(delay):
                break
            lateness = time.monotonic() - next_t
            if lateness >= period:  # whole slots passed: count them missed, do not burst
                skipped = int(lateness // period)
                stats.missed += skipped
                slot += skipped
                next_t += skipped * period
                svc.log.warning("missed control cycles", extra={"missed": skipped, "lateness_ms": lateness * 1e3})
            elif lateness > late_after:
                stats.late += 1
            stats.max_lateness_s = max(stats.max_lateness_s, lateness)
            stats.cycles += 1
            began = time.monotonic()
            try:
                cycle(slot)
            except Exception:
                svc.counters.errors += 1
                svc.log.exception("control cycle failed")
            stats.max_cycle_s = max(stats.max_cycle_s, time.monotonic() - began)

    def supervisor() -> None:
        """Sets up nodes that boot or appear (SDO + NMT start), off the control thread."""
        retry_at: dict[str, float] = {}
        reported: dict[str, str] = {}
        while not svc.stopping.wait(0.05):
            for name in master.pending_setup():
                if time.monotonic() < retry_at.get(name, 0.0):
                    continue
                try:
                    master.set_up(name)
                    svc.log.info("node started", extra={"node": name})
                except Exception as exc:
                    retry_at[name] = time.monotonic() + 1.0
                    svc.log.warning("node set-up failed", extra={"node": name, "error": str(exc)})
                    error = master.setup_errors.get(name)
                    if error and reported.get(name) != error:
                        reported[name] = error
                        faults_out.put(fault(svc.clock.now(), "config_mismatch", error, True))

    # the control thread waits for the GIL at most this long when another thread holds it (default 5 ms)
    sys.setswitchinterval(0.0005)
    # build the typestore and encoders now, not in the first control cycle
    codec.encode(joint_state(0.0, {j: 0.0 for j in crane.joints}, {}))
    codec.encode(fault(0.0, "", "", False))
    # a full collection over everything imported so far takes ~35 ms on this host: a missed cycle
    # every time it runs. Frozen objects are never scanned again; the loop's garbage still is.
    gc.collect()
    gc.freeze()
    svc.thread(control_loop, name="control")
    svc.thread(supervisor, name="nmt-supervisor")
    svc.log.info("bus", extra={"interface": bus.interface, "channel": bus.channel, "port": bus.port,
                               "rate_hz": settings.control_rate_hz})
    try:
        svc.run()
    finally:
        network.disconnect()
        svc.log.info("cycle stats", extra=vars(stats))
