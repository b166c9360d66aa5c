"""`Create2Emulator`: the firmware model served on a pseudo-terminal in a background thread.

The device path handed to clients (`port`) is a symlink that points at the current slave side of
an `os.openpty()` pair, like a udev name for a USB serial adapter. A disconnect closes the master
(the client's reads and writes fail with EIO) and removes the symlink; a reconnect opens a new
pty and points the symlink at it, so a client reopening the same path finds the robot again.
As on a real robot, a lost link does not stop the wheels: the base keeps its last command.

Emulated time runs `time_scale` times faster than wall time in 15 ms steps; when the machine is
too loaded to keep up, emulated time slows down (it never jumps), so physics stays exact.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import shutil
import tempfile
import threading
import time
import tty
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from firmware_bridge.emulator.firmware import Faults, Firmware
from firmware_bridge.emulator.kinematics import BaseModel, BaseState
from firmware_bridge.errors import SimError
from firmware_bridge.oi import protocol as p

log = logging.getLogger(__name__)

_SIDES = {"left": (p.BUMP_LEFT, p.WHEEL_DROP_LEFT), "right": (p.BUMP_RIGHT, p.WHEEL_DROP_RIGHT)}
_SIDES["both"] = (p.BUMP_LEFT | p.BUMP_RIGHT, p.WHEEL_DROP_LEFT | p.WHEEL_DROP_RIGHT)


@dataclass(frozen=True)
class EmulatorStats:
    """Counters of the emulator (bytes, frames, faults) and the firmware's own counters."""

    bytes_out: int
    bytes_dropped: int
    bytes_discarded_offline: int
    garbage_bytes: int
    disconnects: int
    lag_events: int
    firmware: dict[str, int]


class EmulatorClock:
    """The emulator's time as a driver `Clock`: now() is emulated seconds."""

    def __init__(self, emulator: Create2Emulator) -> None:
        self._emu = emulator

    @property
    def scale(self) -> float:
        return self._emu.time_scale

    def now(self) -> float:
        return self._emu.sim_time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self._emu.time_scale)


class Create2Emulator:
    """An emulated iRobot Create 2 on a pseudo-terminal.

    seed: seeds slip, encoder noise and fault bytes. wheel_slip: mean fraction of wheel travel lost
    to the ground, 0..0.5. encoder_noise_ticks: jitter of every encoder reading, ticks ≥ 0.
    time_scale: emulated seconds per wall second (> 0). start_pose: true (x m, y m, theta rad).
    encoder_start: initial raw counts (left, right), 0..65535. link_path: where to put the
    device symlink (default: a fresh temporary directory). battery_capacity_mah / battery_mah:
    the battery's capacity and initial charge (packets 26 / 25; default a full 2696 mAh pack;
    a small one makes a docking trip happen in a short test). charge_rate_ma: charging current
    on the dock. dock_pose: true (x, y) of the home base (default: the start position).
    """

    def __init__(
        self,
        seed: int = 0,
        wheel_slip: float = 0.0,
        encoder_noise_ticks: int = 0,
        time_scale: float = 1.0,
        *,
        start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        encoder_start: tuple[int, int] = (0, 0),
        wheel_accel_mps2: float = 1.0,
        link_path: str | None = None,
        battery_capacity_mah: float = 2696.0,
        battery_mah: float | None = None,
        charge_rate_ma: float = 1500.0,
        dock_pose: tuple[float, float] | None = None,
    ) -> None:
        if not time_scale > 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = float(time_scale)
        model = BaseModel(
            wheel_slip=wheel_slip,
            encoder_noise_ticks=encoder_noise_ticks,
            wheel_accel_mps2=wheel_accel_mps2,
        )
        base = BaseState(x=start_pose[0], y=start_pose[1], theta=start_pose[2])
        base.ticks_left, base.ticks_right = float(encoder_start[0]), float(encoder_start[1])
        if not 0 < battery_capacity_mah <= 65535 or charge_rate_ma < 0:
            raise ValueError("battery_capacity_mah must be in (0, 65535], charge_rate_ma >= 0")
        self._fw = Firmware(
            model=model,
            rng=np.random.default_rng(seed),
            base=base,
            battery_mah=battery_capacity_mah if battery_mah is None else battery_mah,
            battery_capacity_mah=battery_capacity_mah,
            charge_rate_ma=charge_rate_ma,
            dock_xy=dock_pose if dock_pose is not None else (start_pose[0], start_pose[1]),
        )
        self._fault_rng = np.random.default_rng([seed, 1])
        self._lock = threading.RLock()
        self._tmpdir: str | None = None
        self._link_path = link_path
        self._master: int | None = None
        self._slave: int | None = None
        self._pty_name: str | None = None
        self._wake_r, self._wake_w = -1, -1
        self._thread: threading.Thread | None = None
        self._running = False
        self._pending_garbage = bytearray()
        self._drop_next = 0
        self._n = {"out": 0, "dropped": 0, "offline": 0, "garbage": 0, "disc": 0, "lag": 0}

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> str:
        """Open the pty, start the firmware thread; return the device path (`port`)."""
        if self._thread is not None:
            return self.port
        if self._link_path is None:
            self._tmpdir = tempfile.mkdtemp(prefix="create2-")
            self._link_path = os.path.join(self._tmpdir, "ttyCreate2")
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._open_pty()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="create2-emulator", daemon=True)
        self._thread.start()
        log.info(
            "emulated Create 2 on %s (-> %s), time scale %.1f",
            self.port,
            self._pty_name,
            self.time_scale,
        )
        return self.port

    def stop(self) -> None:
        """Stop the thread, close the pty and remove the device symlink."""
        self._running = False
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                os.close(fd)
        self._wake_r = self._wake_w = -1
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __enter__(self) -> Create2Emulator:
        self.start()
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    @property
    def port(self) -> str:
        """The stable device path clients open (a symlink to the current pty slave)."""
        if self._link_path is None:
            raise SimError("emulator not started")
        return self._link_path

    @property
    def pty_path(self) -> str | None:
        """The current /dev/pts/N, or None while disconnected."""
        return self._pty_name

    @property
    def clock(self) -> EmulatorClock:
        """A driver `Clock` that reads emulated time."""
        return EmulatorClock(self)

    # ------------------------------------------------------------------ observation
    def sim_time(self) -> float:
        """Emulated seconds since start (advances in 15 ms steps)."""
        with self._lock:
            return self._fw.sim_time

    def true_pose(self) -> tuple[float, float, float]:
        """Ground-truth (x m, y m, theta rad in (-pi, pi]) of the emulated base."""
        with self._lock:
            b = self._fw.base
            return (float(b.x), float(b.y), float(b.theta))

    def snapshot(self) -> tuple[float, tuple[float, float, float]]:
        """(sim_time, true_pose) read atomically."""
        with self._lock:
            b = self._fw.base
            return float(self._fw.sim_time), (float(b.x), float(b.y), float(b.theta))

    def wheel_speeds(self) -> tuple[float, float]:
        """Actual (left, right) wheel speeds in m/s."""
        with self._lock:
            return (float(self._fw.base.v_left), float(self._fw.base.v_right))

    def commanded_speeds(self) -> tuple[float, float]:
        """Commanded (left, right) wheel speeds in m/s."""
        with self._lock:
            return (self._fw.base.cmd_left, self._fw.base.cmd_right)

    def battery(self) -> tuple[float, float, bool]:
        """(charge mAh, capacity mAh, docked) of the emulated battery."""
        with self._lock:
            fw = self._fw
            return (fw.battery_mah, fw.battery_capacity_mah, fw.docked)

    def mode(self) -> p.Mode:
        with self._lock:
            return self._fw.mode

    def baud(self) -> int:
        """The bit rate last set with the OI Baud command (a pty carries any rate)."""
        with self._lock:
            return self._fw.baud_bps

    def acked(self) -> dict[str, bytes]:
        """Last data bytes of every acknowledge-only command (LEDs, songs, ...)."""
        with self._lock:
            return dict(self._fw.acked)

    def stats(self) -> EmulatorStats:
        with self._lock:
            n = self._n
            return EmulatorStats(
                n["out"],
                n["dropped"],
                n["offline"],
                n["garbage"],
                n["disc"],
                n["lag"],
                dict(self._fw.counters),
            )

    def wait_sim(self, seconds: float) -> None:
        """Block until `seconds` of emulated time passed (at most 10x its wall time + 5 s)."""
        end = self.sim_time() + seconds
        limit = time.monotonic() + 10.0 * seconds / self.time_scale + 5.0
        while self.sim_time() < end and time.monotonic() < limit:
            time.sleep(min(0.005, seconds / self.time_scale))

    # ------------------------------------------------------------------ faults
    def inject_garbage(self, n: int) -> None:
        """Send n random bytes between two stream frames."""
        with self._lock:
            self._pending_garbage += self._fault_rng.integers(
                0, 256, size=n, dtype=np.uint8
            ).tobytes()
        self._wake()

    def drop_bytes(self, n: int) -> None:
        """Silently drop the next n bytes the robot sends."""
        with self._lock:
            self._drop_next += n

    def bump(self, side: str = "both", duration_s: float | None = 0.2) -> None:
        """Press the bumper ('left', 'right', 'both') for duration_s emulated s (None: held)."""
        with self._lock:
            f: Faults = self._fw.faults
            f.bump_bits = _SIDES[side][0]
            f.bump_until = None if duration_s is None else self._fw.sim_time + duration_s
            if duration_s == 0:
                f.bump_bits = 0

    def wheel_drop(self, side: str = "both", duration_s: float | None = None) -> None:
        """Drop the wheel(s) ('left', 'right', 'both'); duration_s 0 clears."""
        with self._lock:
            f = self._fw.faults
            f.drop_bits = _SIDES[side][1]
            f.drop_until = None if duration_s is None else self._fw.sim_time + duration_s
            if duration_s == 0:
                f.drop_bits = 0

    def reboot(self) -> None:
        """Power-cycle the robot: OI Off, stream stopped, encoder counters at 0, boot banner."""
        with self._lock:
            self._send(self._fw.power_cycle())

    def disconnect(self) -> None:
        """Lose the link: close the pty master (client I/O fails with EIO), remove the symlink."""
        with self._lock:
            self._close_pty()
            self._n["disc"] += 1
        self._wake()

    def reconnect(self) -> str:
        """Re-establish the link on a new pty behind the same `port` path; return `port`."""
        with self._lock:
            if self._master is None:
                self._open_pty()
        self._wake()
        return self.port

    # ------------------------------------------------------------------ internals
    def _wake(self) -> None:
        if self._wake_w >= 0:
            with contextlib.suppress(OSError):
                os.write(self._wake_w, b"x")

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation before a client configures the port
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._pty_name = os.ttyname(slave)
        assert self._link_path is not None
        tmp = f"{self._link_path}.{os.getpid()}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(self._pty_name, tmp)
        os.replace(tmp, self._link_path)

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._pty_name = None
        if self._link_path is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._link_path)

    def _send(self, data: bytes) -> None:
        """Write robot -> host bytes (lock held); drops and offline bytes are counted."""
        if self._drop_next and data:
            k = min(self._drop_next, len(data))
            self._drop_next -= k
            self._n["dropped"] += k
            data = data[k:]
        if not data:
            return
        if self._master is None:
            self._n["offline"] += len(data)
            return
        try:
            w = os.write(self._master, data)
        except (BlockingIOError, OSError):
            w = 0
        self._n["out"] += w
        self._n["offline"] += len(data) - w  # nobody reading: the bytes are lost, as on a wire

    def _run(self) -> None:
        period = p.STREAM_PERIOD_S
        wall0 = time.monotonic()
        sim0 = self._fw.sim_time
        while self._running:
            with self._lock:
                target = sim0 + (time.monotonic() - wall0) * self.time_scale
                steps = 0
                while self._fw.sim_time + period <= target + 1e-12 and steps < 8:
                    self._send(self._fw.step(period))
                    steps += 1
                if target - self._fw.sim_time > 8 * period:
                    # too far behind: let emulated time slow down instead of bursting
                    self._n["lag"] += 1
                    wall0, sim0 = time.monotonic(), self._fw.sim_time
                if self._pending_garbage:
                    self._n["garbage"] += len(self._pending_garbage)
                    self._send(bytes(self._pending_garbage))
                    self._pending_garbage.clear()
                next_wall = wall0 + (self._fw.sim_time + period - sim0) / self.time_scale
                master = self._master
            timeout = max(0.0, next_wall - time.monotonic())
            fds = [self._wake_r] + ([master] if master is not None else [])
            try:
                ready, _, _ = select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                continue  # the master was closed under us by disconnect()
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
            if master is not None and master in ready:
                with self._lock:
                    if self._master != master:
                        continue
                    try:
                        data = os.read(master, 4096)
                    except (BlockingIOError, OSError):
                        data = b""
                    if data:
                        self._send(self._fw.receive(data))


def heading_error_deg(a: float, b: float) -> float:
    """|a - b| of two headings (rad) in degrees, wrapped to [0, 180]."""
    return abs(math.degrees(math.remainder(a - b, math.tau)))
