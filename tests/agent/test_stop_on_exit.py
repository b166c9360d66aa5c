"""The robot keeps driving when the agent dies mid-drive (the Create 2's OI has no command
timeout); the unit's `ExecStopPost=` stops it. No systemd here: the test kills the agent daemon
with SIGKILL while the emulated base turns, checks that the wheels keep turning, then runs the
unit file's own ExecStopPost line itself and checks that the emulator's wheels stop."""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from agent.stop import main as stop_main
from agent.stop import stop_argv
from tests.agent.test_end_to_end import ROOT, _agent_cmd, robot  # noqa: F401  (fixture)

UNIT = ROOT / "deploy" / "robocloud-agent.service"


def exec_stop_post(config: Path) -> list[str]:
    """The unit's ExecStopPost command, with the install paths replaced by this checkout's."""
    lines = [ln for ln in UNIT.read_text().splitlines() if ln.startswith("ExecStopPost=")]
    assert len(lines) == 1, "the agent unit must stop the base after every exit"
    argv = shlex.split(lines[0].removeprefix("ExecStopPost=").lstrip("-"))
    assert argv[0] == "/opt/robocloud/.venv/bin/python"
    argv[0] = sys.executable
    i = argv.index("--config")
    assert argv[i + 1] == "/etc/robocloud/agent.toml"
    argv[i + 1] = str(config)
    return argv


def _moving(speeds: tuple[float, float], above: float = 0.02) -> bool:
    return max(abs(speeds[0]), abs(speeds[1])) > above


def test_kill9_mid_drive_then_the_units_stop_command_stops_the_wheels(
    robot: dict[str, Any],  # noqa: F811
) -> None:
    emu = robot["emu"]
    cfg: Path = robot["cfg"]  # the second line of defence alone: no wheel guard
    cfg.write_text(cfg.read_text().replace("[base]\n", "[base]\nstop_guard = false\n"))
    proc = subprocess.Popen(
        [*_agent_cmd(), "--config", str(robot["cfg"])], cwd=ROOT, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 60
        # kill mid-turn: the survey's first turn has ramped up (both wheels commanded > 0.05 m/s)
        while not _moving(emu.commanded_speeds(), 0.05):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_at = time.monotonic()
    # the hazard, as on a real Create 2: nobody tells the base to stop, it keeps turning
    time.sleep(1.0)
    assert _moving(emu.commanded_speeds()) and _moving(emu.wheel_speeds())
    t0 = time.monotonic()
    done = subprocess.run(
        exec_stop_post(robot["cfg"]), cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    command_s = time.monotonic() - t0
    assert done.returncode == 0, done.stderr[-2000:]
    while _moving(emu.wheel_speeds(), 0.0):
        assert time.monotonic() - t0 < 10, "wheels still turning 10 s after the stop command"
        time.sleep(0.005)
    wheels_stop_s = time.monotonic() - t0
    assert emu.commanded_speeds() == (0.0, 0.0)
    print(
        f"stop command {command_s:.2f} s; wheels at rest {wheels_stop_s:.2f} s after it started "
        f"({time.monotonic() - killed_at:.2f} s after the kill, 1 s of it waiting on purpose)"
    )


def test_kill9_mid_drive_the_wheel_guard_stops_the_wheels_at_once(
    robot: dict[str, Any],  # noqa: F811
) -> None:
    """The default: the agent's wheel guard (agent.guard) sees the death through its pipe and
    stops the base itself, with no systemd. bench/faults.py (row agent_kill) times it."""
    emu = robot["emu"]
    proc = subprocess.Popen(
        [*_agent_cmd(), "--config", str(robot["cfg"])], cwd=ROOT, stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not _moving(emu.commanded_speeds(), 0.05):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    dead = time.monotonic()
    while _moving(emu.wheel_speeds(), 0.0):  # generous: the bench measures, the test checks
        assert time.monotonic() - dead < 5, "wheels still turning 5 s after the agent died"
        time.sleep(0.005)
    assert emu.commanded_speeds() == (0.0, 0.0)
    assert proc.stderr is not None
    assert "wheel guard" in proc.stderr.read()  # the guard was there (its log line)


def test_stop_command_reads_the_port_from_the_config(tmp_path: Path) -> None:
    assert stop_argv("/dev/ttyUSB0", 115200, 1.0, 3.0) == [
        "--port", "/dev/ttyUSB0", "--baud", "115200", "--time-scale", "1.0",
        "--connect-timeout", "3.0", "stop",
    ]  # fmt: skip
    bad = tmp_path / "bad.toml"
    bad.write_text("[base]\nbaud = -1\n")
    assert stop_main(["--config", str(bad)]) == 2
    # nothing on the port: a link error (exit 3) within the connect timeout, never a hang
    cfg = tmp_path / "agent.toml"
    cfg.write_text(f'[base]\nport = "{tmp_path / "no-such-tty"}"\n')
    t0 = time.monotonic()
    assert stop_main(["--config", str(cfg), "--connect-timeout", "0.5"]) == 3
    assert time.monotonic() - t0 < 10
