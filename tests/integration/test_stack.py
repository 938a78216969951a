"""`obik stack up/status/down` as a user runs them: real processes, a real router on 127.0.0.1."""

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from shared.bus import BusSettings, alive_services, open_session
from tests.conftest import free_port, wait_for

pytestmark = pytest.mark.integration
PROCESSES = ["api", "router", "sim", "structure", "tracker"]


def obik(*args: str, timeout: float = 60, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _pid_running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_stack_up_status_kill_down(tmp_path):
    port = free_port()
    common = ["--run-dir", str(tmp_path / "run"), "--port", str(port)]
    up = obik("stack", "up", *common, env={"API_PORT": str(free_port()), "API_MODEL_DIR": str(tmp_path / "api")})
    assert up.returncode == 0, up.stderr
    pids = {int(p.read_text()) for p in (tmp_path / "run").glob("*.pid")}
    assert len(pids) == 5
    try:
        status = obik("stack", "status", *common)
        assert status.returncode == 0, status.stdout
        assert status.stdout.count("alive") == 5

        with open_session(BusSettings(connect=[f"tcp/127.0.0.1:{port}"])) as session:
            assert wait_for(lambda: alive_services(session, 0.5) == PROCESSES, 10)
            tracker_pid = int((tmp_path / "run" / "tracker.pid").read_text())
            os.kill(tracker_pid, signal.SIGKILL)
            assert wait_for(lambda: "tracker" not in alive_services(session, 0.5), 10)
            assert alive_services(session, 0.5) == [p for p in PROCESSES if p != "tracker"]

        status = obik("stack", "status", *common)
        assert status.returncode == 1
        assert "absent" in next(line for line in status.stdout.splitlines() if line.startswith("tracker"))
    finally:
        down = obik("stack", "down", *common)
    assert down.returncode == 0, down.stderr
    assert wait_for(lambda: not any(_pid_running(p) for p in pids), 10)
    assert not list((tmp_path / "run").glob("*.pid"))


def test_port_in_use_gives_one_line_naming_the_port(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        result = obik("stack", "up", "--run-dir", str(tmp_path), "--port", str(port))
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert str(port) in result.stderr and "in use" in result.stderr


@pytest.mark.parametrize("args", [["frobnicate"], ["stack", "sideways"], ["stack", "up", "--bogus"]])
def test_usage_errors_exit_2(args):
    result = obik(*args)
    assert result.returncode == 2
    assert "usage" in result.stderr
