"""The wheel guard: a small process beside the agent that stops the base the moment the agent dies.

The Create 2's Open Interface has no command timeout: an agent killed between "drive" and "stop"
(kill -9, the OOM killer, a native crash) leaves the base driving. The unit's `ExecStopPost=`
(`agent.stop`) answers it, but only after systemd noticed the death and Python started again
(0.54-0.67 s measured, bench/stop_on_exit.py). The guard is started by the agent daemon once the
base is open, with the read end of a pipe whose write end only the agent holds. It opens the
serial port at once, write-only and without touching its settings (those of the agent's open
port apply), and blocks reading the pipe. However the agent's process
ends, the kernel closes the write end, the read returns end-of-file and the guard writes Drive
Direct 0 0 (opcode 145) to the port it already holds — no start-up, no connect — and exits. It
does the same on SIGTERM/SIGINT (systemd stopping the unit signals the whole control group).
Drive Direct is obeyed in Safe and Full mode and ignored in Passive, so after a clean exit (the
agent has already stopped the base and left it Passive) the guard's bytes change nothing.

    python -m agent.guard --port /dev/ttyUSB0 --fd N   (started by the agent)

Limits: the guard shares the agent's port; a cut cable or an unplugged USB adapter cannot be
answered from the host (docs/firmware_bridge.md). The `ExecStopPost=` line stays as the second
line of defence.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
from types import FrameType

from firmware_bridge.oi.commands import drive_direct

log = logging.getLogger("agent.guard")
STOP = drive_direct(0, 0)


class Guard:
    """The agent's handle on its guard process (keeps the pipe's write end)."""

    def __init__(self, proc: subprocess.Popen[bytes], write_fd: int) -> None:
        self.proc, self.write_fd = proc, write_fd

    def close(self) -> None:
        """Clean shutdown: closing our end lets the guard send its (harmless) stop and exit."""
        if self.write_fd >= 0:
            os.close(self.write_fd)
            self.write_fd = -1
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def start_guard(port: str, ready_timeout_s: float = 10.0) -> Guard | None:
    """Start the guard for the base on `port`; None (logged) if it did not come up."""
    r, w = os.pipe()  # both non-inheritable: only the guard gets `r`, nobody else gets `w`
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "agent.guard", "--port", port, "--fd", str(r)],
            pass_fds=(r,), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        )  # fmt: skip
    except OSError as exc:
        os.close(r)
        os.close(w)
        log.warning("wheel guard not started: %s", exc)
        return None
    os.close(r)
    guard = Guard(proc, w)
    assert proc.stdout is not None
    import select

    ready, _, _ = select.select([proc.stdout], [], [], ready_timeout_s)
    line = proc.stdout.readline().strip() if ready else b""
    proc.stdout.close()
    if line != b"READY":
        log.warning("wheel guard did not come up (%r); the unit's ExecStopPost remains", line)
        guard.close()
        return None
    log.info("wheel guard %d holds %s", proc.pid, port)
    return guard


def run_guard(port: str, fd: int) -> int:
    # a plain write-only descriptor: pyserial's open would flush the agent's pending input and
    # rewrite the line settings, which belong to the tty, not to a descriptor (the agent's reads
    # then failed: "device reports readiness to read but returned no data")
    try:
        tty = os.open(port, os.O_WRONLY | os.O_NOCTTY)
    except OSError as exc:
        print(f"cannot open {port}: {exc}", flush=True)
        return 3

    def stop_wheels(why: str) -> None:
        try:
            os.write(tty, STOP)
        except OSError as exc:
            log.error("wheel guard: stop not sent after %s: %s", why, exc)
            return
        log.info("wheel guard: wheels stopped (%s)", why)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop_wheels(signal.Signals(signum).name)
        os._exit(0)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print("READY", flush=True)
    while True:
        try:
            if not os.read(fd, 64):  # end of file: the agent's process is gone
                break
        except InterruptedError:
            continue
    stop_wheels("the agent ended")
    os.close(tty)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agent.guard", description=__doc__.split("\n")[0])
    ap.add_argument("--port", required=True)
    ap.add_argument("--fd", type=int, required=True, help="read end of the agent's pipe")
    args = ap.parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    return run_guard(args.port, args.fd)


if __name__ == "__main__":
    sys.exit(main())
