"""Process replay (openpilot style): one service, fed the inputs of a recording, diffed against the
outputs in the same recording.

A case is a directory with a case.toml and its MCAP (see recordings/README.md):

    service = "tests.echo_service"     # run as python -m <service>
    service_name = "echo"              # its liveliness name (default: last part of the module)
    recording = "echo.mcap"
    inputs = ["cycle_command"]         # key names fed to the service, in recorded order
    outputs = ["cycle_events"]         # key names captured and compared, per key in order
    mode = "response"                  # response: one input at a time, wait for its outputs
                                       # paced: inputs at recorded timing (each after the outputs
                                       # recorded before it), outputs collected
    speed = 1.0                        # paced: that timing compressed (services on the sim clock)
    ignore = ["header.stamp"]          # field paths not compared (fnmatch, list items as .N.)
    rtol = 1e-6                        # float tolerances (numpy isclose, NaN == NaN)
    atol = 1e-9
    companions = ["sim.can_devices --tau 0"]   # processes started beside the service (python -m,
                                       # with the case's config), on a CAN bus of the run's own
    last = ["joint_states"]            # streams: only each input's last message is compared, and
                                       # each input gets quiet_s (no waiting on counts)
    can_frames = "can_frames.json"     # the CAN bus is heard too: per input, the last data of each
                                       # CAN id, compared with this file (make-case writes it)
    can_masks = {"320" = "ffffffff00", "000" = ""}   # bytes of a CAN id compared (hex mask; "": not
                                       # at all): not a cycle counter, nor start-up traffic whose
                                       # timing varies (NMT, the SDO configuration)

The service runs as a real process in a Zenoh namespace of its own, with config/sim.toml on the wall
clock (or the case's `config` file, relative to the case directory).
"""
from __future__ import annotations

import dataclasses
import fnmatch
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from canbus import CanBusSettings
from canbus.bus import isolated_env
from runtime import config as cfg
from runtime.health import health
from runtime.processes import terminate
from runtime.session import declare_key_publisher, open_session
from schemas import codec, keys

from .mcapfile import McapWriter
from .reading import Recorded, read
from .replay import wait_for_subscribers

ROOT = Path(__file__).resolve().parent.parent.parent


@dataclass(frozen=True)
class Case:
    service: str
    recording: str
    inputs: list[str]
    outputs: list[str]
    service_name: str = ""
    mode: Literal["response", "paced"] = "response"
    ignore: list[str] = field(default_factory=lambda: ["header.stamp"])
    rtol: float = 1e-6
    atol: float = 1e-9
    # the longest wait for one input's outputs (or, paced, for all): a first frame that loads
    # networks took over 10 s on a slow host under the full suite, and the next input then
    # replaced it in the service's latest-only queue (every output one off)
    timeout_s: float = 40.0
    quiet_s: float = 0.3        # how long to listen for outputs nobody expected
    # with the outputs known (a replay, not make-case): how long an input that answers nothing
    # gets before the next one, to be taken in (perception's joint states before its next frame)
    settle_s: float = 0.3
    speed: float = 1.0          # paced: inputs this many times faster than recorded
    config: str = ""
    # settings changed in the generated wall-clock config (section -> {key: value}), when no
    # `config` is named: the rest stays config/sim.toml's
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    args: list[str] = field(default_factory=list)
    companions: list[str] = field(default_factory=list)
    last: list[str] = field(default_factory=list)
    can_frames: str = ""
    can_masks: dict[str, str] = field(default_factory=dict)
    directory: Path = Path(".")

    @property
    def name(self) -> str:
        return self.service_name or self.service.rsplit(".", 1)[-1]

    @property
    def recording_path(self) -> Path:
        return self.directory / self.recording


def load_case(path: str | os.PathLike) -> Case:
    """A case.toml (or its directory); unknown or mistyped settings are refused with their name."""
    path = Path(path)
    if path.is_dir():
        path = path / "case.toml"
    doc = cfg.load_file(path)
    fields_ = {f.name for f in dataclasses.fields(Case)} - {"directory"}
    values = {k: v for k, v in doc.items()}
    unknown = sorted(set(values) - fields_)
    if unknown:
        raise cfg.ConfigError(f"{path}: unknown setting {unknown[0]!r} (known: {', '.join(sorted(fields_))})")
    case = cfg.build(Case, values, str(path))
    for name in case.inputs + case.outputs:
        keys.lookup(name)
    if case.config and case.settings:
        raise cfg.ConfigError(f"{path}: name a config or change settings, not both")
    if not case.speed > 0:
        raise cfg.ConfigError(f"{path}: speed {case.speed} must be > 0")
    if not set(case.last) <= set(case.outputs):
        raise cfg.ConfigError(f"{path}: last {sorted(set(case.last) - set(case.outputs))} are not outputs")
    return dataclasses.replace(case, directory=path.parent)


def find_cases(root: str | os.PathLike = ROOT / "recordings") -> list[Path]:
    return sorted(Path(root).glob("**/case.toml"))


# --- comparing decoded messages

def plain(value: Any) -> Any:
    """A decoded message as nested dicts, lists and numpy arrays."""
    if dataclasses.is_dataclass(value):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def _ignored(path: str, patterns: list[str]) -> bool:
    return any(path == p or path.startswith(p + ".") or fnmatch.fnmatchcase(path, p) for p in patterns)


def differences(expected: Any, actual: Any, *, ignore: list[str] = (), rtol: float = 1e-6,
                atol: float = 1e-9, path: str = "") -> list[str]:
    """Every difference between two plain() messages, as 'path: expected != actual'."""
    ignore = list(ignore)
    if path and _ignored(path, ignore):
        return []
    where = path or "<message>"
    if isinstance(expected, dict) and isinstance(actual, dict):
        out = []
        for name in expected.keys() | actual.keys():
            sub = f"{path}.{name}" if path else name
            if name not in expected or name not in actual:
                out.append(f"{sub}: present in only one message")
            else:
                out += differences(expected[name], actual[name], ignore=ignore, rtol=rtol, atol=atol, path=sub)
        return sorted(out)
    if isinstance(expected, list) and isinstance(actual, list):
        if len(expected) != len(actual):
            return [f"{where}: {len(expected)} items != {len(actual)} items"]
        out = []
        for i, (e, a) in enumerate(zip(expected, actual)):
            out += differences(e, a, ignore=ignore, rtol=rtol, atol=atol, path=f"{path}.{i}" if path else str(i))
        return out
    if isinstance(expected, np.ndarray) or isinstance(actual, np.ndarray):
        e, a = np.asarray(expected), np.asarray(actual)
        if e.shape != a.shape:
            return [f"{where}: shape {e.shape} != {a.shape}"]
        if e.dtype.kind == "f" or a.dtype.kind == "f":
            bad = ~np.isclose(e, a, rtol=rtol, atol=atol, equal_nan=True)
        else:
            bad = e != a
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            return [f"{where}: {int(bad.sum())} of {e.size} elements differ, first [{i}]: "
                    f"{e.reshape(-1)[i].item()!r} != {a.reshape(-1)[i].item()!r}"]
        return []
    if isinstance(expected, float) or isinstance(actual, float):
        if not (isinstance(expected, (int, float)) and isinstance(actual, (int, float))):
            return [f"{where}: {expected!r} != {actual!r}"]
        same = np.isclose(expected, actual, rtol=rtol, atol=atol, equal_nan=True)
        return [] if same else [f"{where}: {expected!r} != {actual!r}"]
    return [] if expected == actual else [f"{where}: {expected!r} != {actual!r}"]


def compare(case: Case, expected: list[Recorded], produced: list[Recorded]) -> list[str]:
    """Per output key, the produced messages against the recorded ones, in order."""
    out = []
    for name in case.outputs:
        key = keys.lookup(name)
        want = [m for m in expected if m.topic == key.expr]
        got = [m for m in produced if m.topic == key.expr]
        if len(want) != len(got):
            out.append(f"{name}: recorded {len(want)} messages, the service produced {len(got)}")
        for i, (w, g) in enumerate(zip(want, got)):
            try:
                decoded = codec.decode(g.data, key.msgtype)
            except codec.DecodeError as exc:
                out.append(f"{name}[{i}]: {exc}")
                continue
            out += [f"{name}[{i}].{d}" for d in differences(
                plain(codec.decode(w.data, key.msgtype)), plain(decoded),
                ignore=case.ignore, rtol=case.rtol, atol=case.atol)]
    return out


def compare_frames(expected: list[dict[str, str]], actual: list[dict[str, str]],
                   masks: dict[str, str] | None = None) -> list[str]:
    """Per input, each CAN id's last data on the bus against the recorded (only the bytes its
    mask keeps, where it has one)."""
    if len(expected) != len(actual):
        return [f"can_frames: {len(expected)} input windows recorded, {len(actual)} heard"]
    masks = masks or {}

    def masked(can_id: str, data: str | None) -> str | None:
        if data is None or can_id not in masks:
            return data
        mask = bytes.fromhex(masks[can_id])
        return bytes(b & m for b, m in zip(bytes.fromhex(data), mask + b"\xff" * len(data))).hex()
    out = []
    for i, (e, a) in enumerate(zip(expected, actual)):
        for can_id in sorted(e.keys() | a.keys()):
            if masks.get(can_id) == "":   # an empty mask: the id is not compared at all
                continue
            if masked(can_id, e.get(can_id)) != masked(can_id, a.get(can_id)):
                out.append(f"can_frames[{i}].{can_id}: {e.get(can_id)} != {a.get(can_id)}")
    return out


# --- running a service on recorded inputs

@dataclass
class Run:
    produced: list[Recorded]          # outputs, log_time placed so that they group with their input
    inputs: list[Recorded]
    returncode: int | None
    service_output: str
    can_frames: list[dict[str, str]] = field(default_factory=list)   # per input: CAN id -> last data


class BusListener:
    """Every CAN frame on the run's bus, with its arrival time (the case's `can_frames`)."""

    def __init__(self, settings):
        from canbus import open_bus
        self._bus = open_bus(settings)
        self.frames: list[tuple[int, int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(0.1)
            if msg is not None:
                self.frames.append((time.monotonic_ns(), msg.arbitration_id, bytes(msg.data)))

    def windows(self, marks: list[int]) -> list[dict[str, str]]:
        """Per window [marks[i], marks[i + 1]): the last data of each CAN id, as hex."""
        bounds = list(marks) + [2 ** 63]
        out = [{} for _ in marks]
        for at, can_id, data in self.frames:
            for i in range(len(marks)):
                if bounds[i] <= at < bounds[i + 1]:
                    out[i][f"{can_id:03x}"] = data.hex()
                    break
        return [dict(sorted(w.items())) for w in out]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._bus.shutdown()


def _lasts(case: Case, inputs: list[Recorded], produced: list[Recorded]) -> list[Recorded]:
    """Of the `last` keys, only each input's last message is kept (streams have no fixed count)."""
    if not case.last:
        return produced
    exprs = {keys.lookup(n).expr for n in case.last}
    bounds = [m.log_time for m in inputs] + [float("inf")]
    keep, final = [], {}
    for m in produced:
        if m.topic not in exprs:
            keep.append(m)
            continue
        window = max(i for i in range(len(inputs)) if bounds[i] <= m.log_time) if inputs else 0
        final[(window, m.topic)] = m
    return sorted(keep + list(final.values()), key=lambda m: m.log_time)


WALL_CONFIG = "wall.toml"   # the sim config on wall time, written per run and removed after it


def _config_file(case: Case, override: Path | None) -> Path:
    if override is not None:
        return override
    if case.config:
        return case.directory / case.config
    doc = tomllib.loads((ROOT / "config" / "sim.toml").read_text())
    doc.setdefault("clock", {})["source"] = "wall"
    for section, values in case.settings.items():
        node = doc
        for part in section.split("."):
            node = node.setdefault(part, {})
        node.update(values)
    path = Path(tempfile.mkdtemp(prefix="process-replay-")) / WALL_CONFIG
    path.write_text(cfg.dump_toml(doc))
    return path


def _wait_alive(session, name: str, proc, timeout: float = 30.0) -> None:
    expr = keys.lookup("alive").format(service=name)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{name} exited with {proc.returncode} before it was live")
        if any(r.ok is not None for r in session.liveliness().get(expr, timeout=0.5)):
            return
        time.sleep(0.1)
    raise TimeoutError(f"{name} was not live within {timeout} s")


RESEND_AFTER_S = 5.0   # an input with no answer by then is checked against the service's messages_in
PACED_WAIT_S = 10.0    # paced: the longest an input waits for the outputs recorded before it


def _messages_in(session, name: str) -> int | None:
    """The service's count of samples received (its health), None when it does not answer."""
    h = health(session, name)
    return None if h is None else int(h.messages_in)


def expected_counts(case: Case, inputs: list[Recorded], expected: list[Recorded]) -> list[int]:
    """How many recorded outputs follow each input before the next one (response mode)."""
    times = [m.log_time for m in inputs] + [float("inf")]
    return [sum(1 for o in expected if times[i] <= o.log_time < times[i + 1]) for i in range(len(inputs))]


def run_service(case: Case, inputs: list[Recorded], counts: list[int] | None, config: Path | None = None) -> Run:
    """Start the case's service in a fresh namespace, feed it `inputs`, capture its outputs.

    counts: outputs expected after each input (response mode waits for them, up to timeout_s, or
    gives the input settle_s when none is expected); paced mode waits for their sum after the last
    input. None (make-case: not known yet): listen quiet_s after each input.
    """
    listen_s = case.quiet_s if counts is None else case.settle_s
    counts = [0] * len(inputs) if counts is None else counts
    namespace = f"replay-{uuid.uuid4().hex[:10]}"
    config_path = _config_file(case, config)
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", LOADER_ZENOH_NAMESPACE=namespace,
               LOADER_CONFIG=str(config_path), **isolated_env(namespace))
    companions = [subprocess.Popen([sys.executable, "-m", *shlex.split(c), "--config", str(config_path)],
                                   cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                  for c in case.companions]
    bus = None
    if case.can_frames:
        section = cfg.load_file(config_path).get("can_bridge", {}).get("bus", {})
        bus = BusListener(dataclasses.replace(
            cfg.build(CanBusSettings, section, str(config_path)),
            channel=env["LOADER_CAN_CHANNEL"], port=int(env["LOADER_CAN_PORT"])))
    marks: list[int] = []
    log = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen([sys.executable, "-m", case.service, "--config", str(config_path), *case.args],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, text=True)
    settings = cfg.zenoh_settings(cfg.load_file(config_path), str(config_path))
    session = open_session(dataclasses.replace(settings, namespace=namespace))
    captured: list[tuple[str, bytes, int]] = []
    arrived = threading.Condition()

    def on_output(sample):
        with arrived:
            captured.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns()))
            arrived.notify_all()

    def wait_count(n: int, timeout: float) -> None:
        with arrived:
            arrived.wait_for(lambda: len(captured) >= n, timeout)

    produced: list[Recorded] = []
    try:
        _wait_alive(session, case.name, proc)
        subs = [session.declare_subscriber(keys.lookup(n).expr, on_output) for n in case.outputs]
        pubs = {keys.lookup(n).expr: declare_key_publisher(session, keys.lookup(n)) for n in case.inputs}
        if not wait_for_subscribers(pubs.values(), 10.0):
            raise TimeoutError(f"{case.name} did not subscribe to every input key {sorted(pubs)}")
        if case.mode == "response":
            received = _messages_in(session, case.name)
            due = 0    # outputs due by now: a late answer to one input (a first frame loading
            #            networks) may come in while the next one waits, and counts there
            for i, (m, count) in enumerate(zip(inputs, counts)):
                before = len(captured)
                due += count
                marks.append(time.monotonic_ns())
                pubs[m.topic].put(m.data)
                if case.last:   # a stream's count says nothing: give each input its time
                    time.sleep(case.quiet_s)
                elif count:
                    deadline = time.monotonic() + case.timeout_s
                    wait_count(due, min(RESEND_AFTER_S, case.timeout_s))
                    # Zenoh can drop a put even after the publisher matched the service's
                    # subscriber (under the full suite the counting service once received 13 of
                    # its 14 frames). Sent again only if the service's own counter says it never
                    # arrived: a slow answer (networks loading) is waited for, not re-sent.
                    if (len(captured) < due and received is not None
                            and _messages_in(session, case.name) == received + i):
                        pubs[m.topic].put(m.data)
                    wait_count(due, max(deadline - time.monotonic(), 0.0))
                else:
                    time.sleep(listen_s)
                with arrived:
                    new = captured[before:]
                # place each output just after its input so that a regenerated case groups alike
                produced += [Recorded(t, keys.by_expr(t).msgtype, m.log_time + k + 1, m.log_time + k + 1, d)
                             for k, (t, d, _) in enumerate(new)]
            time.sleep(case.quiet_s)
            with arrived:
                late = captured[len(produced):]
            last = inputs[-1].log_time if inputs else 0
            produced += [Recorded(t, keys.by_expr(t).msgtype, last + len(produced) + k + 1, last, d)
                         for k, (t, d, _) in enumerate(late)]
        else:
            first = inputs[0].log_time if inputs else 0
            started = time.monotonic_ns()
            due, in_step = 0, True
            for m, count in zip(inputs, counts):
                delay = (started + (m.log_time - first) / case.speed - time.monotonic_ns()) / 1e9
                if delay > 0:
                    time.sleep(delay)
                # Not before the outputs recorded ahead of this input have come: an answer must
                # not overtake the request it answers (the coordinator case's pile came while the
                # service, slowed by the full suite, had not yet asked, and its cycle stopped
                # there). The schedule moves on by the wait; a service out of step (fewer outputs
                # than recorded: the diff reports it) is not waited for again.
                if in_step and len(captured) < due:
                    waited_from = time.monotonic_ns()
                    wait_count(due, PACED_WAIT_S)
                    in_step = len(captured) >= due
                    started += time.monotonic_ns() - waited_from
                due += count
                marks.append(time.monotonic_ns())
                pubs[m.topic].put(m.data)
            wait_count(sum(counts), case.timeout_s)
            time.sleep(case.quiet_s)
            with arrived:
                produced = [Recorded(t, keys.by_expr(t).msgtype, stamp := first + int((at - started) * case.speed),
                                     stamp, d) for t, d, at in captured]
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
        terminate(proc)
        for companion in companions:
            terminate(companion)
        frames = bus.windows(marks) if bus is not None else []
        if bus is not None:
            bus.close()
        log.seek(0)
        output = log.read()
        log.close()
        if config is None and not case.config:
            shutil.rmtree(config_path.parent, ignore_errors=True)
    return Run(_lasts(case, inputs, produced), inputs, proc.returncode, output, frames)


@dataclass
class Result:
    case: Case
    differences: list[str]
    run: Run


def run_case(case: Case, config: Path | None = None) -> Result:
    """Feed the service the case's recorded inputs and diff its outputs against the recorded ones."""
    input_exprs = {keys.lookup(n).expr for n in case.inputs}
    output_exprs = {keys.lookup(n).expr for n in case.outputs}
    messages = list(read(case.recording_path, input_exprs | output_exprs))
    inputs = [m for m in messages if m.topic in input_exprs]
    expected = [m for m in messages if m.topic in output_exprs]
    run = run_service(case, inputs, expected_counts(case, inputs, expected), config)
    diffs = compare(case, _lasts(case, inputs, expected), run.produced)
    if case.can_frames:
        diffs += compare_frames(json.loads((case.directory / case.can_frames).read_text()), run.can_frames,
                                case.can_masks)
    if run.returncode not in (0, None):
        diffs.append(f"{case.service} exited with {run.returncode}")
    return Result(case, diffs, run)


def write_case(case: Case, source: str | os.PathLike, directory: str | os.PathLike,
               limit: int | None = None) -> tuple[Path, int, int, list[str]]:
    """(Re)generate a case: take the input keys from `source` (any recording: a live stack run or
    the case's own file), run the service on them now, and write inputs plus the outputs it produced
    as the case's reference MCAP with its case.toml. Returns (case.toml, inputs, outputs, and how
    the outputs differ from those in `source`, if it has any)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    input_exprs = {keys.lookup(n).expr for n in case.inputs}
    output_exprs = {keys.lookup(n).expr for n in case.outputs}
    messages = list(read(source, input_exprs | output_exprs))
    all_inputs = [m for m in messages if m.topic in input_exprs]
    inputs = all_inputs[:limit]
    cut = all_inputs[len(inputs)].log_time if len(inputs) < len(all_inputs) else float("inf")
    source_outputs = [m for m in messages if m.topic in output_exprs and m.log_time < cut]
    case = dataclasses.replace(case, directory=directory)
    # nothing is expected yet: after each input (response) or after the last (paced) the harness
    # listens quiet_s, so quiet_s must exceed the service's response time
    run = run_service(case, inputs, None)
    if run.returncode not in (0, None):
        raise RuntimeError(f"{case.service} exited with {run.returncode}:\n{run.service_output[-2000:]}")
    target = directory / case.recording
    scratch = target.with_suffix(".tmp")
    scratch.unlink(missing_ok=True)
    writer = McapWriter(scratch)
    for m in sorted(inputs + run.produced, key=lambda m: m.log_time):
        key = keys.by_expr(m.topic)
        writer.add_message(writer.key_channel(key, m.topic), m.log_time, m.publish_time, m.data)
    writer.finish()
    scratch.replace(target)
    if case.can_frames:
        (directory / case.can_frames).write_text(json.dumps(run.can_frames, indent=1) + "\n")
    toml = directory / "case.toml"
    toml.write_text(_case_toml(case))
    against_source = compare(case, source_outputs, run.produced) if source_outputs else []
    return toml, len(inputs), len(run.produced), against_source


def _case_toml(case: Case) -> str:
    def value(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{value(k)} = {value(x)}" for k, x in v.items()) + "}"
        return repr(v)
    lines = ["# Process-replay case (runtime/recording/process_replay.py; how-to in recordings/README.md)."]
    defaults = Case(service="", recording="", inputs=[], outputs=[])
    for f in dataclasses.fields(Case):
        if f.name == "directory":
            continue
        v = getattr(case, f.name)
        if f.name in ("service", "recording", "inputs", "outputs") or v != getattr(defaults, f.name):
            lines.append(f"{f.name} = {value(v)}")
    return "\n".join(lines) + "\n"
