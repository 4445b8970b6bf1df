"""CAN bridge: setpoint-to-feedback latency and the control rate it sustains (floor: 100 Hz, no missed cycle).

Three processes: this one (streams joint_setpoints at 100 Hz over Zenoh like the trajectory
service, with a step on the slew every 0.2 s), the bridge (python -m services.can_bridge) and the
simulated devices (python -m sim.can_devices --tau 0: joints jump to their target, so the latency is
the chain's, not a joint model's). The CAN bus is udp_multicast on a group and port of its own.

Latency: from the put of the first setpoint carrying a new slew value (at a random phase against
the bridge's cycle) to the first JointState on Zenoh showing it (Zenoh -> bridge cycle -> RPDO ->
PLC -> joint -> encoder TPDO -> bridge -> Zenoh). The offset between the bridge's and the encoders'
free-running 10 ms cycles is fixed within a run, so p50 moves by a few ms from run to run. Rate: cycles the bridge ran, late (> half a period after the slot) and missed (a whole
slot skipped), from the bridge's log; RPDO sets the PLC received, cycle-counter gaps and the
intervals between sets, from the devices.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_can_bridge.py [--seconds 30] [--no-realtime] [--plot PNG]
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parent.parent

# A bare SCHED_FIFO 100 Hz timer at the control thread's priority, run beside the bridge: the slots
# it misses are stalls of the host (CPU steal, other SCHED_FIFO work), not of the bridge.
REFERENCE_TIMER = """
import os, sys, time, json
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(21))
period, end = 0.01, time.monotonic() + float(sys.argv[1])
next_t, missed, late_max = time.monotonic(), [], 0.0
while next_t < end:
    next_t += period
    time.sleep(max(0.0, next_t - time.monotonic()))
    lateness = time.monotonic() - next_t
    late_max = max(late_max, lateness)
    if lateness >= period:
        missed.append(time.time())
        next_t += int(lateness // period) * period
print(json.dumps({"missed_at": missed, "max_lateness_s": late_max}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--step-every", type=float, default=0.2, help="seconds between slew steps")
    ap.add_argument("--plot", default=str(ROOT / "out" / "bench_can_bridge.png"))
    ap.add_argument("--bridge-log", help="also write the bridge's log here")
    ap.add_argument("--no-realtime", dest="realtime", action="store_false",
                    help="run the devices and this process at normal priority (default: SCHED_FIFO, as the "
                         "bridge is by config; the devices stand in for hardware that other work cannot starve)")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_can_"))
    config = tmp / "wall.toml"
    config.write_text((ROOT / "config" / "sim.toml").read_text().replace('source = "sim"', 'source = "wall"'))
    os.environ.update(
        LOADER_CONFIG=str(config), LOADER_ZENOH_NAMESPACE=f"bench-{uuid.uuid4().hex[:8]}",
        LOADER_CAN_CHANNEL=f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}",
        LOADER_CAN_PORT=str(30000 + uuid.uuid4().int % 30000))

    from schemas import codec
    from runtime.realtime import run_realtime
    from tests import procs

    JointState = codec.msgtype("sensor_msgs/msg/JointState")
    names = ["slew", "main_boom", "outer_boom", "telescope", "rotator"]
    home = np.array([0.0, 0.2, -1.0, 0.5, 0.0])
    stats_file = tmp / "devices.json"

    z = procs.session()
    arrivals: list[tuple[float, float]] = []  # (monotonic time, slew)
    states_sub = z.declare_subscriber(
        "loader/crane/joint_states",
        lambda s: arrivals.append((time.monotonic(), codec.decode(s.payload.to_bytes(), "sensor_msgs/msg/JointState").position[0])))
    put = procs.typed_pub(z, "joint_setpoints")
    if args.realtime:
        run_realtime(10)
    devices = subprocess.Popen([sys.executable, "-m", "sim.can_devices", "--tau", "0", "--initial",
                                ",".join(f"{n}={v}" for n, v in zip(names, home)), "--stats-out", str(stats_file),
                                "--realtime-priority", "10" if args.realtime else "0"],
                               cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    steps: list[tuple[float, float]] = []  # (monotonic time of the first put, slew value)
    try:
        with procs.running("services.can_bridge", zsession=z) as bridge:
            deadline = time.monotonic() + 10
            while not arrivals and time.monotonic() < deadline:
                time.sleep(0.05)
            if not arrivals:
                raise SystemExit("no joint_states from the bridge within 10 s")
            target = home.copy()
            period = 0.01
            reference = subprocess.Popen([sys.executable, "-c", REFERENCE_TIMER, str(args.seconds + 1.0)],
                                         stdout=subprocess.PIPE, text=True)
            start = time.monotonic()
            warmup = 1.0
            window_wall = time.time() + warmup
            next_put, next_step = start, start + warmup
            bar = tqdm(total=int(args.seconds), desc="streaming setpoints", unit="s")
            done_s = 0
            while (now := time.monotonic()) < start + warmup + args.seconds:
                if now >= next_step:
                    # alternate +-0.05 rad around 0: far above the 0.38 mrad encoder step, below the jump guard
                    target[0] = 0.05 if target[0] <= 0 else -0.05
                    target[0] += random.uniform(-0.01, 0.01)
                    next_step += args.step_every
                    # a random phase against the bridge's and the encoders' 10 ms cycles, so the
                    # figures average over phases instead of measuring one fixed alignment
                    time.sleep(random.uniform(0.0, period))
                    next_put = time.monotonic()
                    steps.append((next_put, target[0]))
                put(JointState(header=codec.header(time.time()), name=names, position=target.copy(),
                               velocity=np.zeros(5), effort=np.zeros(0)))
                next_put += period
                time.sleep(max(0.0, next_put - time.monotonic()))
                if int(now - start - warmup) > done_s:
                    bar.update(1)
                    done_s += 1
            bar.close()
            measure_end = time.monotonic()
            window_wall = (window_wall, time.time())
        bridge_log = bridge.output
        if args.bridge_log:
            Path(args.bridge_log).write_text(bridge_log)
    finally:
        devices.terminate()
        devices.wait(timeout=10)
        states_sub.undeclare()
        z.close()

    log = [json.loads(line) for line in bridge_log.splitlines() if line.startswith("{")]
    cycle_stats = next(e for e in log if e["msg"] == "cycle stats")
    in_window = lambda t: window_wall[0] <= t <= window_wall[1]  # noqa: E731
    bridge_missed = sum(e["missed"] for e in log if e["msg"] == "missed control cycles" and in_window(e["t"]))
    dev = json.loads(stats_file.read_text())
    plc_gaps = sum(1 for t in dev["gap_times"] if in_window(t))
    ref = json.loads(reference.communicate(timeout=30)[0])
    ref_missed = sum(1 for t in ref["missed_at"] if in_window(t))

    times = np.array([t for t, _ in arrivals])
    slews = np.array([s for _, s in arrivals])
    latencies = []
    for (t_put, value), nxt in zip(steps, steps[1:] + [(measure_end, None)]):
        idx = np.nonzero((times >= t_put) & (times < nxt[0]) & (np.abs(slews - value) < 1e-3))[0]
        if idx.size:
            latencies.append(times[idx[0]] - t_put)
    latencies_ms = np.array(latencies) * 1e3
    window = (times >= steps[0][0]) & (times <= measure_end)
    state_rate = (window.sum() - 1) / (times[window][-1] - times[window][0])
    intervals_ms = np.array(dev["commit_intervals_s"]) * 1e3
    late_at_plc = int((intervals_ms > 15.0).sum())

    print(f"setpoint-to-feedback latency over {len(latencies)}/{len(steps)} steps: "
          f"p50 {np.median(latencies_ms):.1f} ms, p90 {np.percentile(latencies_ms, 90):.1f} ms, "
          f"p99 {np.percentile(latencies_ms, 99):.1f} ms, max {latencies_ms.max():.1f} ms")
    print(f"bridge cycles (whole run, start-up included): {cycle_stats['cycles']}, late {cycle_stats['late']}, missed {cycle_stats['missed']}, "
          f"max lateness {cycle_stats['max_lateness_s'] * 1e3:.1f} ms, longest cycle {cycle_stats['max_cycle_s'] * 1e3:.1f} ms")
    print(f"PLC received {dev['received_sets']} RPDO sets, cycle-counter gaps (missed cycles) {dev['missed_cycles']}, "
          f"deadline holds {dev['deadline_holds']}; set interval p50 {np.median(intervals_ms):.2f} ms, "
          f"p99 {np.percentile(intervals_ms, 99):.2f} ms, max {intervals_ms.max():.2f} ms, >15 ms: {late_at_plc}")
    print(f"joint_states on Zenoh: {state_rate:.1f} Hz")
    print(f"in the {args.seconds:.0f} s measured window: bridge missed {bridge_missed} cycles, "
          f"PLC saw {plc_gaps} cycle-counter gaps; a bare SCHED_FIFO reference timer missed {ref_missed} "
          f"(max lateness {ref['max_lateness_s'] * 1e3:.1f} ms)")
    with open("/proc/loadavg") as fh:
        print(f"host load average (1 min): {fh.read().split()[0]} on {os.cpu_count()} CPUs")
    floor = bridge_missed == 0 and plc_gaps == 0 and state_rate >= 99.0
    print(f"floor (100 Hz, all joints, no missed cycle): {'MET' if floor else 'NOT MET'}")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.hist(latencies_ms, bins=40, color="tab:blue")
    a.axvline(np.median(latencies_ms), color="k", ls="--", label=f"p50 {np.median(latencies_ms):.1f} ms")
    a.set(xlabel="setpoint -> JointState latency (ms)", ylabel="steps", title="Zenoh -> CANopen -> Zenoh")
    a.legend()
    b.hist(intervals_ms, bins=80, color="tab:green", log=True)
    b.set(xlabel="interval between RPDO sets at the PLC (ms)", ylabel="count",
          title=f"control cycle: {dev['received_sets']} sets, {dev['missed_cycles']} missed")
    fig.tight_layout()
    Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.plot, dpi=100)
    print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
