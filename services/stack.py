"""``obik stack``: the router and the four services as local processes, with pid and log files in one run
directory. ``up`` waits (with a deadline) until every process is present on the bus; ``down`` sends SIGTERM,
then SIGKILL after a timeout; ``status`` asks the bus who is alive."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.access import OPERATOR, password_file, setup
from shared.bus import BusSettings, alive_services, open_session

SERVICES = ("sim", "tracker", "structure", "api")
PROCESSES = ("router", *SERVICES)


class StackError(RuntimeError):
    """A one-line, user-facing reason why a stack command could not do its job."""


@dataclass(frozen=True)
class StackConfig:
    run_dir: Path
    host: str = "127.0.0.1"
    port: int = 7447
    timeout_s: float = 60.0
    secure: bool = False  # an authenticated bus with access control, credentials under run_dir/bus

    @property
    def bus_dir(self) -> Path:
        return self.run_dir / "bus"

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.host}:{self.port}"

    def pid_file(self, name: str) -> Path:
        return self.run_dir / f"{name}.pid"

    def log_file(self, name: str) -> Path:
        return self.run_dir / f"{name}.log"


def _read_pid(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError):
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        if state == "Z":
            return False
    return True


def running_pids(cfg: StackConfig) -> dict[str, int]:
    """The stack's processes that are still running, by name."""
    pids = {}
    for name in PROCESSES:
        pid = _read_pid(cfg.pid_file(name))
        if pid is not None and _pid_alive(pid):
            pids[name] = pid
    return pids


def _check_port_free(host: str, port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # connections in TIME_WAIT do not count
        try:
            s.bind((host, port))
        except OSError as exc:
            raise StackError(f"port {port} on {host} is already in use") from exc


def _client(cfg: StackConfig) -> BusSettings:
    """The bus as the operator joins it (the command line, on a secured bus as ``operator``)."""
    return BusSettings(mode="client", connect=[cfg.endpoint], connect_timeout_ms=2000, **_credentials(cfg, OPERATOR))


def _credentials(cfg: StackConfig, user: str) -> dict[str, Any]:
    if not cfg.secure:
        return {}
    return {"user": user, "password_file": password_file(cfg.bus_dir, user)}


def _bus_env(cfg: StackConfig, user: str) -> dict[str, str]:
    creds = _credentials(cfg, user)
    if not creds:
        return {}
    return {"OBIK_ZENOH_USER": user, "OBIK_ZENOH_PASSWORD_FILE": str(creds["password_file"].resolve())}


def _spawn(cfg: StackConfig, name: str, module: str, bus_env: dict[str, str]) -> int:
    env = {**os.environ, **bus_env}
    with cfg.log_file(name).open("ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", module],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
    cfg.pid_file(name).write_text(f"{proc.pid}\n")
    return proc.pid


def up(cfg: StackConfig, extra_env: dict[str, str] | None = None) -> dict[str, int]:
    """Start the router and the services; return their pids once all are present on the bus."""
    if running := running_pids(cfg):
        raise StackError(f"a stack is already running from {cfg.run_dir} (pids {sorted(running.values())})")
    _check_port_free(cfg.host, cfg.port)
    cfg.run_dir.mkdir(parents=True, exist_ok=True)
    env = dict(extra_env or {})
    env["OBIK_ZENOH_MULTICAST"] = "false"
    router_env = {**env, "OBIK_ZENOH_MODE": "router", "OBIK_ZENOH_LISTEN": json.dumps([cfg.endpoint])}
    if cfg.secure:
        router_env["OBIK_ZENOH_CONFIG"] = str(setup(cfg.bus_dir).resolve())
    pids = {"router": _spawn(cfg, "router", "shared.router", router_env)}
    client_env = {**env, "OBIK_ZENOH_MODE": "client", "OBIK_ZENOH_CONNECT": json.dumps([cfg.endpoint])}
    for name in SERVICES:
        pids[name] = _spawn(cfg, name, f"services.{name}", {**client_env, **_bus_env(cfg, name)})
    try:
        wait_until_present(cfg, set(PROCESSES))
    except StackError:
        down(cfg)
        raise
    return pids


def wait_until_present(cfg: StackConfig, names: set[str]) -> None:
    """Poll the bus until every process in ``names`` is present, or raise after ``cfg.timeout_s``."""
    deadline = time.monotonic() + cfg.timeout_s
    missing = set(names)
    while time.monotonic() < deadline:
        dead = [n for n in names if n not in running_pids(cfg)]
        if dead:
            raise StackError(f"{', '.join(sorted(dead))} exited during start-up: see {cfg.log_file(dead[0])}")
        try:
            with open_session(_client(cfg)) as session:
                while time.monotonic() < deadline:
                    missing = names - set(alive_services(session, timeout_s=1.0))
                    if not missing:
                        return
                    if dead := [n for n in names if n not in running_pids(cfg)]:
                        break
                    time.sleep(0.1)
        except Exception:  # the router is not listening yet
            time.sleep(0.1)
    raise StackError(f"not present on the bus after {cfg.timeout_s:.0f} s: {', '.join(sorted(missing))}")


def status(cfg: StackConfig) -> list[tuple[str, int | None, bool]]:
    """(name, pid or None, present on the bus) for the router and every service."""
    pids = running_pids(cfg)
    alive: set[str] = set()
    if "router" in pids:
        with contextlib.suppress(Exception), open_session(_client(cfg)) as session:
            alive = set(alive_services(session, timeout_s=1.0))
    return [(name, pids.get(name), name in alive) for name in PROCESSES]


def down(cfg: StackConfig, grace_s: float = 5.0) -> list[str]:
    """Stop the services, then the router: SIGTERM, SIGKILL after ``grace_s``. Returns the names stopped."""
    stopped: list[str] = []
    for group in (SERVICES, ("router",)):
        pids = {n: p for n, p in running_pids(cfg).items() if n in group}
        for pid in pids.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(_pid_alive(p) for p in pids.values()):
            time.sleep(0.05)
        for pid in pids.values():
            if _pid_alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        stopped.extend(pids)
    for name in PROCESSES:
        cfg.pid_file(name).unlink(missing_ok=True)
    return stopped
