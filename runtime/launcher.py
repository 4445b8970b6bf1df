"""Run the stack as local processes (no Docker engine needed).

    python -m runtime.launcher up [--profile sim] [--only plant,perception] [--config FILE] [--secure]
    python -m runtime.launcher list [--profile sim]

The process table (schemas/processes.py) is the one list of services: the launcher takes each
process's module, restart policy and profiles from it, in its order. compose.yaml runs the same
processes in containers and is checked against the table (tests/test_dataflow.py); `--compose FILE`
runs a compose file's services instead (its `command`, `environment`, `restart`, `profiles`).
Locally every process is a Zenoh peer on loopback, so the compose settings that point services at
the router (LOADER_ZENOH_*) are left out, and services marked `x-local: {skip: true}` (the router)
are not started. Each service is started, waited for until its liveliness token appears,
restarted if it crashes (per its restart policy, with back-off), and stopped with SIGTERM (SIGKILL
after a grace period) in reverse order.

`--secure` runs the deployment's secured router on this host too (config/router/router.json5:
usrpwd and the ACL generated from the key table), with fresh passwords per run, and makes every
service its client with its own user, as compose does: then no other process on the host can put
a key (setpoints included) that the key table does not give it.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from schemas import keys, processes

from . import config as cfg
from .processes import terminate
from .session import open_session

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "compose.yaml"
ROUTER_CONFIG = ROOT / "config" / "router" / "router.json5"
RESTARTING = {"always", "unless-stopped", "on-failure"}


class ComposeError(ValueError):
    pass


@dataclasses.dataclass
class ServiceSpec:
    name: str
    command: list[str]
    environment: dict[str, str]
    restart: str
    profiles: list[str]


def load_compose(path: Path = COMPOSE) -> dict:
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise ComposeError(f"{path}: not found") from None
    except yaml.YAMLError as exc:
        raise ComposeError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ComposeError(f"{path}: no services: table")
    return doc


def local_services(doc: dict, profiles: list[str] = (), source: str = "compose.yaml") -> list[ServiceSpec]:
    """The services a local run starts, in compose order."""
    specs = []
    for name, body in doc["services"].items():
        if (body.get("x-local") or {}).get("skip"):
            continue
        wanted = body.get("profiles") or []
        if wanted and not set(wanted) & set(profiles):
            continue
        command = body.get("command")
        if not isinstance(command, list) or not all(isinstance(c, str) for c in command):
            raise ComposeError(f"{source}: services.{name}.command must be a list of strings")
        env = body.get("environment") or {}
        if isinstance(env, list):
            env = dict(item.split("=", 1) for item in env)
        env = {k: str(v) for k, v in env.items() if not k.startswith("LOADER_ZENOH_")}
        specs.append(ServiceSpec(name, command, env, body.get("restart", "no"), wanted))
    return specs


def table_services(profiles: list[str] = ()) -> list[ServiceSpec]:
    """The services a local run starts, from the process table, in its order."""
    return [ServiceSpec(p.name, p.command, {"LOADER_CONFIG": processes.CONFIG}, p.restart, list(p.profiles))
            for p in processes.wanted(list(profiles))]


class Process:
    def __init__(self, spec: ServiceSpec, command: list[str], env: dict, log_dir: Path):
        self.spec = spec
        self.command = command
        self.env = env
        self.log_path = log_dir / f"{spec.name}.log"
        self.proc: subprocess.Popen | None = None
        self.restarts = 0
        self.wanted = True
        self.lock = threading.Lock()

    def start(self) -> None:
        command = [sys.executable if c == "python" else c for c in self.command]
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(command, cwd=ROOT, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        log.close()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)


class SecureRouter:
    """The deployment's secured router on this host: a fresh password per router user in a private
    folder, the router (runtime.router with config/router/router.json5) on a loopback port, and
    the environment that makes a process its client as one user."""

    def __init__(self, log_dir: Path):
        self.folder = Path(tempfile.mkdtemp(prefix="loader-router-"))   # 0700
        self.log_path = log_dir / "zenoh-router.log"
        lines = []
        for user in processes.router_users():
            password = secrets.token_urlsafe(18)
            path = self.folder / user
            path.write_text(password)
            path.chmod(0o600)
            lines.append(f"{user}:{password}")
        self.credentials = self.folder / "credentials.txt"
        self.credentials.write_text("\n".join(lines) + "\n")
        self.credentials.chmod(0o600)
        with socket.socket() as probe:   # a free loopback port for this run
            probe.bind(("127.0.0.1", 0))
            self.port = probe.getsockname()[1]
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 20.0) -> None:
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "runtime.router", str(ROUTER_CONFIG), "--listen",
                                      self.endpoint, "--credentials", str(self.credentials)],
                                     cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        log.close()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the router exited with {self.proc.returncode}; see {self.log_path}")
            with socket.socket() as probe:
                if probe.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.1)
        raise TimeoutError(f"the router did not listen on {self.endpoint} within {timeout:.0f} s; see {self.log_path}")

    def client_env(self, user: str) -> dict[str, str]:
        return {"LOADER_ZENOH_MODE": "client", "LOADER_ZENOH_CONNECT": self.endpoint,
                "LOADER_ZENOH_MULTICAST_SCOUTING": "false", "LOADER_ZENOH_USER": user,
                "LOADER_ZENOH_PASSWORD_FILE": str(self.folder / user)}

    def stop(self) -> None:
        if self.proc is not None:
            terminate(self.proc)
        shutil.rmtree(self.folder, ignore_errors=True)


class Stack:
    """The compose stack as local processes; a context manager for tests and evaluations.

        with Stack(profiles=["sim"], extra_args={"plant": ["--speed", "0"]}) as stack:
            stack.kill("perception")         # it comes back by its restart policy
    """

    def __init__(self, compose: Path | str | None = None, profiles: list[str] = ("sim",), *,
                 only: list[str] | None = None, exclude: list[str] = (), config: str | None = None,
                 extra_args: dict[str, list[str]] | None = None, env: dict[str, str] | None = None,
                 log_dir: Path | str | None = None, live_timeout: float = 60.0,
                 echo=print, secure: bool = False):
        # compose None: the process table (schemas/processes.py); else that compose file's services
        if compose is None:
            specs, source = table_services(list(profiles)), "schemas/processes.py"
        else:
            specs, source = local_services(load_compose(Path(compose)), list(profiles), str(compose)), str(compose)
        known = {s.name for s in specs}
        for name in list(only or []) + list(exclude) + list(extra_args or {}):
            if name not in known:
                raise ComposeError(f"{source}: no local service {name!r} (have: {', '.join(sorted(known))})")
        self.specs = [s for s in specs if (not only or s.name in only) and s.name not in exclude]
        self.config = config
        self.extra_args = extra_args or {}
        self.env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", **(env or {}))
        if config:
            self.env["LOADER_CONFIG"] = str(config)
        self.log_dir = Path(log_dir or ROOT / "out" / "logs")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.live_timeout = live_timeout
        self.echo = echo
        self.processes: dict[str, Process] = {}
        self._stopping = threading.Event()
        self._watcher: threading.Thread | None = None
        self.session = None
        self.secure = secure
        self.router: SecureRouter | None = None
        if secure:   # the router's ACL names the keys as they are, without a namespace prefix
            self.env.pop("LOADER_ZENOH_NAMESPACE", None)

    def _command(self, spec: ServiceSpec) -> list[str]:
        command = list(spec.command)
        if self.config and "--config" in command:
            command[command.index("--config") + 1] = str(self.config)
        return command + list(self.extra_args.get(spec.name, []))

    def start(self) -> "Stack":
        # the launcher's own session sees what its services see (namespace included)
        launcher_env = self.env
        if self.secure:
            self.router = SecureRouter(self.log_dir)
            self.router.start()
            launcher_env = dict(self.env, **self.router.client_env("operator"))
        settings = cfg.zenoh_settings(cfg.load_file(self.env.get("LOADER_CONFIG")), "launcher", launcher_env)
        self.session = open_session(settings)
        for spec in self.specs:
            env = dict(self.env, **{k: v for k, v in spec.environment.items() if k != "LOADER_CONFIG" or not self.config})
            if self.router is not None:
                env.update(self.router.client_env(spec.name))
            process = Process(spec, self._command(spec), env, self.log_dir)
            self.processes[spec.name] = process
            process.start()
        for name in self.processes:
            self.wait_live(name)
        self.echo(self.status_table())
        self._watcher = threading.Thread(target=self._watch, name="launcher-watch", daemon=True)
        self._watcher.start()
        return self

    def is_live(self, name: str) -> bool:
        expr = keys.lookup("alive").format(service=name)
        return any(r.ok is not None for r in self.session.liveliness().get(expr, timeout=0.5))

    def wait_live(self, name: str, timeout: float | None = None) -> None:
        process = self.processes[name]
        deadline = time.monotonic() + (timeout or self.live_timeout)
        while time.monotonic() < deadline:
            if self.is_live(name):
                return
            if not process.alive() and process.spec.restart not in RESTARTING:
                raise RuntimeError(f"{name} exited with {process.proc.returncode}; see {process.log_path}")
            time.sleep(0.2)
        raise TimeoutError(f"{name} was not live within {timeout or self.live_timeout:.0f} s; see {process.log_path}")

    def _watch(self) -> None:
        while not self._stopping.wait(0.5):
            for name, process in self.processes.items():
                with process.lock:
                    if self._stopping.is_set() or not process.wanted or process.alive():
                        continue
                    code = process.proc.returncode
                    if process.spec.restart not in RESTARTING or (process.spec.restart == "on-failure" and code == 0):
                        continue
                    time.sleep(min(0.5 * 2 ** min(process.restarts, 4), 8.0))  # back-off
                    if self._stopping.is_set():
                        return
                    process.restarts += 1
                    self.echo(f"launcher: {name} exited with {code}; restart {process.restarts}")
                    process.start()

    def kill(self, name: str) -> None:
        """SIGKILL one service (it comes back by its restart policy)."""
        self.processes[name].signal(signal.SIGKILL)

    def restart(self, name: str) -> None:
        process = self.processes[name]
        with process.lock:
            self._terminate(process)
            process.start()
        self.wait_live(name)

    def _terminate(self, process: Process, grace: float = 15.0) -> int | None:
        if not process.alive():
            return process.proc.returncode if process.proc else None
        if not terminate(process.proc, grace):
            self.echo(f"launcher: {process.spec.name} ignored SIGTERM for {grace:.0f} s; killed it")
        return process.proc.returncode

    def stop(self) -> dict[str, int | None]:
        self._stopping.set()
        codes = {}
        for name, process in reversed(list(self.processes.items())):
            process.wanted = False
            with process.lock:
                codes[name] = self._terminate(process)
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.router is not None:
            self.router.stop()
        return codes

    def status_table(self) -> str:
        rows = [f"{'service':<16} {'pid':>7} {'live':<5} {'restarts':>8}  command"]
        for name, p in self.processes.items():
            pid = p.proc.pid if p.alive() else "-"
            rows.append(f"{name:<16} {pid:>7} {'yes' if self.is_live(name) else 'no':<5} {p.restarts:>8}  "
                        f"{' '.join(p.command[1:])}")
        return "\n".join(rows)

    def __enter__(self) -> "Stack":
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="launcher", description="run the stack as local processes")
    parser.add_argument("action", choices=["up", "list"])
    parser.add_argument("--compose", help="run this compose file's services (default: schemas/processes.py)")
    parser.add_argument("--profile", action="append", default=[], help="compose profiles (sim, view)")
    parser.add_argument("--only", help="comma-separated services")
    parser.add_argument("--exclude", default="", help="comma-separated services")
    parser.add_argument("--config", help="deployment file for every service")
    parser.add_argument("--secure", action="store_true",
                        help="run the secured router here too (usrpwd + ACL) with every service its client")
    args = parser.parse_args(argv)
    try:
        if args.action == "list":
            specs = (local_services(load_compose(Path(args.compose)), args.profile) if args.compose
                     else table_services(args.profile))
            for spec in specs:
                print(f"{spec.name:<16} restart={spec.restart:<15} {' '.join(spec.command)}")
            return
        stack = Stack(args.compose, args.profile, only=args.only.split(",") if args.only else None,
                      exclude=[e for e in args.exclude.split(",") if e], config=args.config, secure=args.secure)
    except (ComposeError, cfg.ConfigError) as exc:
        raise SystemExit(f"launcher: {exc}")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with stack:
        print(f"launcher: {len(stack.processes)} services up; logs in {stack.log_dir}; Ctrl-C stops them",
              flush=True)
        while not stop.wait(1.0):
            pass
        print("launcher: stopping", flush=True)
    print("launcher: all stopped", flush=True)


if __name__ == "__main__":
    main()
