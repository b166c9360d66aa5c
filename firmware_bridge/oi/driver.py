"""`Create2`: an iRobot Create 2 over its serial Open Interface (real robot or emulator).

Threads: the caller's thread runs the motion primitives; one background thread owns the link.
It reads and parses the sensor stream, integrates odometry, applies the safety rules (bump,
wheel drop, mode loss, command watchdog) and, when the link is lost, reopens it with
exponential back-off and re-initialises the robot (Start, the wanted mode, wheels stopped,
stream). Every wait is bounded; failures reach the caller as `LinkError`, `MotionError` or
`SafetyStop` from `firmware_bridge.errors`, never as a hang.

Time: all durations (timeouts, ramps, watchdog) are robot seconds read from a `Clock`. With a
real robot that is wall time (`time_scale=1`). Against an emulator running N times faster than
real time, pass `time_scale=N` (or the emulator's own `clock`) and every period keeps its meaning.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol

from firmware_bridge.errors import LinkError, MotionError, SafetyStop
from firmware_bridge.oi import commands as cmd
from firmware_bridge.oi import protocol as p
from firmware_bridge.oi.clock import Clock, ScaledClock
from firmware_bridge.oi.link import SerialLink
from firmware_bridge.oi.motion import (
    HeadingController,
    LineController,
    MotionLimits,
    along_track,
    bearing_to,
    ideal_duration,
    wheel_speeds,
)
from firmware_bridge.oi.odometry import (
    CREATE2,
    Geometry,
    OdometryState,
    Pose2D,
    update,
    wrap_angle,
    wrap_delta,
)
from firmware_bridge.oi.parser import StreamFrame, StreamParser
from firmware_bridge.oi.safety import SensorState, from_values, refuse_reason, stop_reason

log = logging.getLogger(__name__)

DEFAULT_STREAM = (7, 35, 43, 44, 21, 22, 23, 25, 26)  # bumps/drops, mode, encoders, battery
_MODES = {"passive": p.Mode.PASSIVE, "safe": p.Mode.SAFE, "full": p.Mode.FULL}


@dataclass(frozen=True)
class DriverConfig:
    """Driver settings; durations in robot seconds (> 0).

    mode: OI mode to run in ("safe" keeps the firmware's cliff/wheel-drop reflexes, "full" not,
    "passive" reads sensors only). stream_ids: packets streamed every 15 ms (must include 7, 35,
    43, 44). watchdog_s: wheels stop when no motion command came for this long. link_timeout_s:
    the link counts as lost after this long without a good frame (never under 0.1 s of wall
    time). connect_timeout_s / reconnect_timeout_s: how long connect() and a motion interrupted
    by a lost link wait for the link. backoff_*: reconnection back-off (doubles up to max).
    mode_delay_s: pause after Start and mode commands (the OI needs a moment to switch).
    settle_s: at most this long for the base to come to rest after a primitive.
    link_timeout_min_wall_s / watchdog_min_wall_s / timeout_min_wall_s: wall-clock floors of
    the link timeout, the watchdog and the extra time a primitive gets over its ideal duration
    (default timeouts only), so that a time-scaled emulator on a loaded machine (scheduling
    gaps of 10-20 ms wall were measured here at load ~4 on 2 cores) does not trip them falsely;
    at time_scale 1 they change nothing.
    """

    mode: str = "safe"
    stream_ids: tuple[int, ...] = DEFAULT_STREAM
    limits: MotionLimits = field(default_factory=MotionLimits)
    watchdog_s: float = 0.5
    link_timeout_s: float = 0.5
    connect_timeout_s: float = 3.0
    reconnect_timeout_s: float = 3.0
    backoff_initial_s: float = 0.05
    backoff_max_s: float = 1.0
    mode_delay_s: float = 0.1
    settle_s: float = 0.3
    link_timeout_min_wall_s: float = 0.5
    watchdog_min_wall_s: float = 0.2
    timeout_min_wall_s: float = 2.0

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {sorted(_MODES)}")
        missing = {7, 35, 43, 44} - set(self.stream_ids)
        if missing:
            raise ValueError(f"stream_ids must include {sorted(missing)}")
        for pid in self.stream_ids:
            if not p.is_known_packet(pid):
                raise ValueError(f"unknown packet id {pid}")


@dataclass(frozen=True)
class DriverStats:
    """Counters since the driver was created."""

    good_frames: int
    bad_checksum: int
    bad_layout: int
    skipped_bytes: int
    link_losses: int
    reconnects: int
    watchdog_trips: int
    safety_stops: int
    odometry_glitches: int


class Controller(Protocol):
    """A closed-loop motion: `step` returns (v m/s, omega rad/s) or None when done."""

    def reset(self) -> None: ...

    def step(self, heading: float, pose: Pose2D, dt: float) -> tuple[float, float] | None: ...


class _Timeout(MotionError):
    """A wait for a frame passed its deadline (a primitive's timeout, or the end of settling)."""


class _LinkDown(Exception):
    """Internal: the link went down while a primitive waited for a frame."""


_DOWN, _HANDSHAKE, _UP, _CLOSED = "down", "handshake", "up", "closed"
_ORIGIN = Pose2D(0.0, 0.0, 0.0)


class Create2:
    """An iRobot Create 2 on `port` (e.g. /dev/ttyUSB0 or an emulator's pty) at `baud` bit/s.

    Use as a context manager or call connect()/close(). `pose` is encoder odometry in the frame
    where the driver connected (x forward, y left in metres, theta CCW in rad).
    """

    def __init__(
        self,
        port: str,
        baud: int = p.BAUD_DEFAULT,
        *,
        config: DriverConfig | None = None,
        clock: Clock | None = None,
        time_scale: float = 1.0,
        geometry: Geometry = CREATE2,
    ) -> None:
        self.port = port
        self.cfg = config or DriverConfig()
        self.clock: Clock = clock if clock is not None else ScaledClock(time_scale)
        self.geometry = geometry
        self._link = SerialLink(port, baud, read_timeout_s=0.01)
        self._parser = StreamParser(self.cfg.stream_ids)
        self._cond = threading.Condition(threading.RLock())
        self._state = _DOWN
        self._thread: threading.Thread | None = None
        self._wanted_mode = _MODES[self.cfg.mode]
        self._sensors = SensorState()
        self._odom = OdometryState()
        self._seq = 0
        self._last_frame_t = 0.0
        self._last_cmd_t = 0.0
        self._wheels = (0, 0)  # last commanded (right, left) mm/s
        self._motion: str | None = None
        self._safety: str | None = None
        self._abort = False
        self._last_error = ""
        self._raw: bytearray | None = None
        self._bad_logged: tuple[int, int] = (0, 0)
        self._bad_log_t = -math.inf
        self._n = dict.fromkeys(("losses", "reconnects", "watchdog", "safety", "glitches"), 0)

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Create2:
        self.connect()
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def connect(self) -> None:
        """Open the link, Start the OI, enter the configured mode, start the stream.

        Retries with back-off for `connect_timeout_s`; raises LinkError if no sensor frame arrived.
        """
        if self._thread is not None:
            return
        self._state = _DOWN
        self._thread = threading.Thread(target=self._run, name=f"create2-{self.port}", daemon=True)
        self._thread.start()
        if not self._wait_up(self.cfg.connect_timeout_s):
            err = self._last_error or "no sensor stream"
            self.close()
            raise LinkError(
                f"no Create 2 on {self.port} within {self.cfg.connect_timeout_s:.1f} s: {err}"
            )

    def close(self) -> None:
        """Stop the wheels, pause the stream, return the OI to Passive, close the port."""
        with self._cond:
            was_up = self._state == _UP
            self._abort = True
        if was_up:
            try:
                self._link.write(
                    cmd.drive_direct(0, 0) + cmd.pause_resume_stream(False) + cmd.start()
                )
            except LinkError as e:
                log.warning("could not stop the wheels on close: %s", e)
        with self._cond:
            self._state = _CLOSED
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        self._link.close()

    # ------------------------------------------------------------------ state
    @property
    def pose(self) -> Pose2D:
        """Odometry pose (x m, y m, theta rad in (-pi, pi])."""
        with self._cond:
            return self._odom.pose

    @property
    def heading(self) -> float:
        """Unwrapped odometry heading (rad), for multi-turn bookkeeping."""
        with self._cond:
            return self._odom.heading

    def reset_pose(self, pose: Pose2D = _ORIGIN) -> None:
        """Set the odometry pose (the frame's origin moves; encoder bookkeeping is kept)."""
        with self._cond:
            o = self._odom
            self._odom = OdometryState(
                pose.x, pose.y, pose.theta, o.left_raw, o.right_raw, o.distance_m
            )

    @property
    def sensors(self) -> SensorState:
        """The latest sensor frame (bumps, wheel drops, OI mode, battery, raw encoders)."""
        with self._cond:
            return self._sensors

    @property
    def connected(self) -> bool:
        return self._state == _UP

    @property
    def stats(self) -> DriverStats:
        s, n = self._parser.stats, self._n
        return DriverStats(
            s.good_frames, s.bad_checksum, s.bad_layout, s.skipped_bytes, n["losses"],
            n["reconnects"], n["watchdog"], n["safety"], n["glitches"],
        )  # fmt: skip

    # ------------------------------------------------------------------ modes and raw commands
    def start(self) -> None:
        """Start (128): Passive mode; the wheels stop and actuator commands are ignored."""
        self._set_mode(p.Mode.PASSIVE, cmd.start())

    def safe(self) -> None:
        """Safe mode (131): driving allowed; the firmware stops on wheel drop and cliff."""
        self._set_mode(p.Mode.SAFE, cmd.safe())

    def full(self) -> None:
        """Full mode (132): driving allowed, no firmware reflexes (the driver's rules apply)."""
        self._set_mode(p.Mode.FULL, cmd.full())

    def _set_mode(self, mode: p.Mode, data: bytes) -> None:
        self._require_up("mode change")
        self._wanted_mode = mode
        self._write(data)
        self.clock.sleep(self.cfg.mode_delay_s)

    def seek_dock(self) -> None:
        """Seek Dock (143): the robot drives itself home and charges there (OI Passive).

        The wheels are the firmware's until the next motion primitive, which re-enters the
        configured mode (and so ends the docking behaviour and the charging)."""
        self._require_up("seek_dock")
        with self._cond:
            self._wheels = (0, 0)
        self._write(cmd.drive_direct(0, 0) + cmd.seek_dock())

    def set_baud(self, bps: int) -> None:
        """Baud (129): switch robot and host to `bps` (one of protocol.BAUD_CODES' rates)."""
        code = cmd.baud_code(bps)
        self._require_up("set_baud")
        self._write(cmd.baud(code))
        self.clock.sleep(0.1)  # the OI needs 100 ms before bytes at the new rate
        self._link.set_baud(bps)

    def query(self, ids: Sequence[int], timeout_s: float = 0.5) -> dict[int, int]:
        """Query List (149) once, with the stream paused; returns the decoded single packets."""
        request = cmd.query_list(ids)  # ValueError for an id the specification does not have
        size = sum(p.packet_size(i) for i in ids)
        self._require_up("query")
        self._write(cmd.pause_resume_stream(False))
        self._sleep_min_wall(3 * p.STREAM_PERIOD_S, 0.03)
        with self._cond:
            self._raw = bytearray()
        try:
            self._write(request)
            end = self.clock.now() + timeout_s
            with self._cond:
                while self._raw is not None and len(self._raw) < size:
                    left = end - self.clock.now()
                    if left <= 0:
                        raise LinkError(
                            f"query {list(ids)}: {len(self._raw)} of {size} bytes in {timeout_s} s"
                        )
                    self._cond.wait(left / self.clock.scale)
                raw = bytes(self._raw or b"")[:size]
        finally:
            with self._cond:
                self._raw = None
                self._last_frame_t = self.clock.now()
            self._write(cmd.pause_resume_stream(True))
        out: dict[int, int] = {}
        at = 0
        for i in ids:
            n = p.packet_size(i)
            out.update(cmd.decode_packet_data(i, raw[at : at + n]))
            at += n
        return out

    def set_velocity(self, v_mps: float, omega_rps: float) -> None:
        """Drive at v (m/s, |v| ≤ max_speed) and omega (rad/s, CCW+) until the next command.

        Must be repeated within `watchdog_s`, or the watchdog stops the wheels.
        """
        self._require_up("set_velocity")
        with self._cond:
            reason = refuse_reason(self._sensors, forward=v_mps > 0)
        if reason is not None and (v_mps or omega_rps):
            raise SafetyStop(f"set_velocity refused: {reason}", reason)
        lim = self.cfg.limits
        v = max(-lim.max_speed_mps, min(lim.max_speed_mps, v_mps))
        self._command(v, omega_rps, ramp=False)  # the robot's own acceleration limit applies

    def drive_direct(self, right_mps: float, left_mps: float) -> None:
        """Drive Direct (145) with wheel speeds in m/s (|each| ≤ 0.5); watchdog applies."""
        self._require_up("drive_direct")
        self._command_wheels(right_mps, left_mps)

    def stop(self) -> None:
        """Stop the wheels now and abort a running primitive (it raises MotionError)."""
        with self._cond:
            self._abort = self._motion is not None
        self._command_wheels(0.0, 0.0)

    # ------------------------------------------------------------------ motion primitives
    def rotate(
        self, angle_rad: float, *, max_rate_rps: float | None = None, timeout_s: float | None = None
    ) -> Pose2D:
        """Turn in place by angle_rad (CCW+, any size, multi-turn allowed) closed on odometry.

        Rate ≤ max_rate_rps (default limits.max_turn_rate_rps), ramped by turn_accel_rps2; ends
        within limits.angle_tol_rad of the target by odometry. Returns the final odometry pose;
        MotionError on timeout (default: timeout_factor x ideal time + margin), SafetyStop on a
        safety stop, LinkError if the link is lost and does not come back.
        """
        lim = self.cfg.limits
        wmax = min(max_rate_rps or lim.max_turn_rate_rps, lim.max_turn_rate_rps)
        tmo = timeout_s or self._timeout(angle_rad, wmax, lim.turn_accel_rps2)
        ctl = HeadingController(
            self.heading + angle_rad,
            wmax,
            lim.turn_accel_rps2,
            lim.min_turn_rate_rps,
            lim.angle_tol_rad,
        )
        return self._run_motion("rotate", tmo, False, ctl)

    def drive(
        self, distance_m: float, *, speed_mps: float | None = None, timeout_s: float | None = None
    ) -> Pose2D:
        """Drive straight by distance_m (negative = backwards), holding the start heading.

        Speed ≤ speed_mps (default limits.max_speed_mps, ≤ 0.5 m/s), ramped by accel_mps2; ends
        within limits.distance_tol_m along track by odometry. Errors as for rotate().
        """
        lim = self.cfg.limits
        with self._cond:
            o = self._odom
        tx, ty = o.x + distance_m * math.cos(o.heading), o.y + distance_m * math.sin(o.heading)
        vmax = min(speed_mps or lim.max_speed_mps, lim.max_speed_mps)
        tmo = timeout_s or self._timeout(distance_m, vmax, lim.accel_mps2)
        ctl = LineController(
            tx,
            ty,
            vmax,
            lim.accel_mps2,
            lim.min_speed_mps,
            lim.distance_tol_m,
            lim.heading_gain,
            o.heading,
        )
        return self._run_motion("drive", tmo, distance_m > 0, ctl)

    def arc(
        self,
        radius_m: float,
        angle_rad: float,
        *,
        speed_mps: float | None = None,
        timeout_s: float | None = None,
    ) -> Pose2D:
        """Drive on a circle of radius_m (centre left if > 0) until the heading turned by angle_rad.

        Forward speed is omega * radius_m (≤ speed_mps): a left arc (radius > 0) with angle > 0
        goes forward, with angle < 0 backwards. |radius_m| ≥ 0.05 m; for 0 use rotate().
        """
        if abs(radius_m) < 0.05:
            raise MotionError(f"arc radius {radius_m} m too small; use rotate()")
        lim = self.cfg.limits
        vmax = min(speed_mps or lim.max_speed_mps, lim.max_speed_mps)
        wmax = min(lim.max_turn_rate_rps, vmax / abs(radius_m))
        walpha = min(lim.turn_accel_rps2, lim.accel_mps2 / abs(radius_m))
        wmin = min(lim.min_turn_rate_rps, 2 * lim.min_speed_mps / abs(radius_m))
        tmo = timeout_s or self._timeout(angle_rad, wmax, walpha)
        ctl = HeadingController(
            self.heading + angle_rad, wmax, walpha, wmin, lim.angle_tol_rad, radius_m
        )
        return self._run_motion("arc", tmo, angle_rad * radius_m > 0, ctl)

    def go_to(
        self, x: float, y: float, theta: float | None = None, *, speed_mps: float | None = None
    ) -> Pose2D:
        """Go to (x m, y m) in the odometry frame, then face theta (rad) if given.

        Rotate towards the point, drive to it steering on its bearing, rotate to theta. Ends
        within about limits.distance_tol_m / angle_tol_rad by odometry. Errors as for rotate().
        """
        lim = self.cfg.limits
        dist, bearing = bearing_to(self.pose, x, y)
        if dist > 2 * lim.distance_tol_m:
            if abs(bearing) > math.radians(1.0):
                self.rotate(bearing)
            along = along_track(self.pose, x, y)
            vmax = min(speed_mps or lim.max_speed_mps, lim.max_speed_mps)
            tmo = self._timeout(along, vmax, lim.accel_mps2)
            ctl = LineController(
                x,
                y,
                vmax,
                lim.accel_mps2,
                lim.min_speed_mps,
                lim.distance_tol_m,
                lim.heading_gain,
                None,
            )
            self._run_motion("go_to", tmo, along > 0, ctl)
        if theta is not None:
            turn = wrap_angle(theta - self.pose.theta)
            if abs(turn) > lim.angle_tol_rad:
                self.rotate(turn)
        return self.pose

    def _timeout(self, amount: float, vmax: float, accel: float) -> float:
        lim = self.cfg.limits
        margin = max(lim.timeout_margin_s, self.cfg.timeout_min_wall_s * self.clock.scale)
        return lim.timeout_factor * ideal_duration(amount, vmax, accel) + margin

    # ------------------------------------------------------------------ the closed loop
    def _run_motion(self, name: str, timeout_s: float, forward: bool, ctl: Controller) -> Pose2D:
        self._require_up(name)
        self._ensure_mode()
        with self._cond:
            reason = refuse_reason(self._sensors, forward)
            if reason is not None:
                raise SafetyStop(f"{name} refused: {reason}", reason)
            self._safety = None
            self._abort = False
            self._motion = name
            seq = self._seq
        deadline = self.clock.now() + timeout_s
        try:
            # The loop runs until the controller is satisfied with the base at rest: if the
            # base coasted out of tolerance after the stop (link or scheduling latency), it
            # corrects from rest, at most `passes` times.
            for _ in range(4):
                last = self.clock.now()
                ctl.reset()
                while True:
                    odom, seq = self._wait_frame(seq, deadline, name)
                    now = self.clock.now()
                    out = ctl.step(odom.heading, odom.pose, now - last)
                    last = now
                    if out is None:
                        break
                    self._command(*out)
                self._command_wheels(0.0, 0.0)
                seq = self._settle(name, seq)
                with self._cond:
                    o = self._odom
                if ctl.step(o.heading, o.pose, 0.0) is None:
                    break
            return self.pose
        except (_LinkDown, LinkError):
            # the link went down while waiting for a frame, or under a command being written
            # (the reader thread closes the port when it sees the loss): the same event
            if self._wait_up(self.cfg.reconnect_timeout_s):
                self._quiet_stop()
                raise SafetyStop(
                    f"{name}: link to {self.port} lost; re-established, wheels stopped", "link"
                ) from None
            raise LinkError(
                f"{name}: link to {self.port} lost and not back within "
                f"{self.cfg.reconnect_timeout_s:.1f} s "
                f"({self._last_error}); the robot keeps its last command until the link returns"
            ) from None
        except BaseException:
            self._quiet_stop()
            raise
        finally:
            with self._cond:
                self._motion = None

    def _wait_frame(self, seq: int, deadline: float, name: str) -> tuple[OdometryState, int]:
        with self._cond:
            while True:
                if self._safety is not None:
                    r = self._safety
                    raise SafetyStop(f"{name} stopped: {r}", r)
                if self._abort:
                    raise MotionError(f"{name} interrupted by stop()")
                if self._state != _UP:
                    raise _LinkDown
                if self._seq > seq:
                    return self._odom, self._seq
                left = deadline - self.clock.now()
                if left <= 0:
                    raise _Timeout(f"{name} timed out")
                self._cond.wait(min(left, self.cfg.link_timeout_s) / self.clock.scale)

    def _settle(self, name: str, seq: int) -> int:
        """Wait until 3 frames in a row show ≤ 1 tick of motion per wheel (≤ settle_s)."""
        end = self.clock.now() + self.cfg.settle_s
        with self._cond:
            last = (self._odom.left_raw or 0, self._odom.right_raw or 0)
        still = 0
        while still < 3:
            try:
                odom, seq = self._wait_frame(seq, end, name)
            except _Timeout:
                break  # settled enough; a safety stop or a lost link propagates
            cur = (odom.left_raw or 0, odom.right_raw or 0)
            moved = max(abs(wrap_delta(cur[0], last[0])), abs(wrap_delta(cur[1], last[1])))
            still = still + 1 if moved <= 1 else 0
            last = cur
        return seq

    # ------------------------------------------------------------------ link plumbing
    def _require_up(self, what: str) -> None:
        if self._state == _CLOSED:
            raise LinkError(f"{what}: driver for {self.port} is closed")
        if self._thread is None:
            raise LinkError(f"{what}: not connected; call connect()")
        if not self._wait_up(self.cfg.reconnect_timeout_s):
            raise LinkError(f"{what}: no link to {self.port} ({self._last_error})")

    def _wait_up(self, timeout_s: float) -> bool:
        end = self.clock.now() + timeout_s
        with self._cond:
            while self._state != _UP:
                left = end - self.clock.now()
                if left <= 0 or self._state == _CLOSED:
                    return False
                self._cond.wait(left / self.clock.scale)
            return True

    def _ensure_mode(self) -> None:
        with self._cond:
            mode, wanted = self._sensors.mode, self._wanted_mode
        if wanted != mode and wanted in (p.Mode.SAFE, p.Mode.FULL):
            log.info("robot in %s mode, re-entering %s", mode.name, wanted.name)
            self._write(cmd.safe() if wanted == p.Mode.SAFE else cmd.full())
            self._sleep_min_wall(self.cfg.mode_delay_s, 0.005)
        if wanted == p.Mode.PASSIVE:
            raise MotionError("the driver is in passive mode: call safe() or full() to drive")

    def _write(self, data: bytes) -> None:
        try:
            self._link.write(data)
        except LinkError as e:
            self._lost(str(e))
            raise

    def _command(self, v_mps: float, omega_rps: float, ramp: bool = True) -> None:
        r, left = wheel_speeds(
            v_mps, omega_rps, self.geometry.wheel_base_m, p.MAX_WHEEL_MM_S / 1000.0
        )
        # Ramp in wheel space: both wheels move towards the new command by the same fraction,
        # at most accel_mps2 * dt for the larger change, so a late or abrupt command (braking
        # after a scheduling gap) never changes the path's curvature mid-way.
        with self._cond:
            r0, l0 = self._wheels[0] / 1000.0, self._wheels[1] / 1000.0
            dt = min(max(self.clock.now() - self._last_cmd_t, 0.0), 0.1)
        step = self.cfg.limits.accel_mps2 * max(dt, p.STREAM_PERIOD_S)
        big = max(abs(r - r0), abs(left - l0))
        if ramp and big > step:
            k = step / big
            r, left = r0 + k * (r - r0), l0 + k * (left - l0)
        self._command_wheels(r, left)

    def _command_wheels(self, right_mps: float, left_mps: float) -> None:
        r, left = round(right_mps * 1000.0), round(left_mps * 1000.0)
        with self._cond:
            self._wheels = (r, left)
            self._last_cmd_t = self.clock.now()
        self._write(cmd.drive_direct(r, left))

    def _quiet_stop(self) -> None:
        try:
            self._command_wheels(0.0, 0.0)
        except LinkError as e:
            log.warning("could not stop the wheels: %s", e)

    def _sleep_min_wall(self, robot_s: float, wall_s: float) -> None:
        self.clock.sleep(max(robot_s, wall_s * self.clock.scale))

    def _lost(self, why: str) -> None:
        with self._cond:
            if self._state not in (_UP, _HANDSHAKE):
                return
            self._state = _DOWN
            self._last_error = why
            self._n["losses"] += 1
            self._cond.notify_all()
        log.warning("link to %s lost: %s", self.port, why)
        self._link.close()

    def _handshake(self) -> None:
        """(Re)initialise the robot: Start (wheels stop), mode, wheels zero, stream."""
        self._link.open()
        w = self._link.write
        if self._odom.left_raw is not None and not self._probe_alive():
            # Silent robot: it is in Off mode, i.e. it rebooted (or was stopped) while the link
            # was down, and its encoder counters restarted: continue odometry from the new counts.
            with self._cond:
                o = self._odom
                self._odom = OdometryState(o.x, o.y, o.heading, None, None, o.distance_m)
                self._n["glitches"] += 1
            log.warning("%s: robot was off (rebooted?): odometry re-anchored", self.port)
        w(cmd.start())
        self._sleep_min_wall(self.cfg.mode_delay_s, 0.005)
        if self._wanted_mode != p.Mode.PASSIVE:
            w(cmd.safe() if self._wanted_mode == p.Mode.SAFE else cmd.full())
            self._sleep_min_wall(self.cfg.mode_delay_s, 0.005)
            w(cmd.drive_direct(0, 0))
        self._parser.set_expected(self.cfg.stream_ids)
        w(cmd.stream(self.cfg.stream_ids))
        with self._cond:
            self._wheels = (0, 0)
            self._state = _HANDSHAKE
            self._last_frame_t = self.clock.now()

    def _probe_alive(self) -> bool:
        """True if the robot answers a Sensors(35) or is still streaming (not in Off mode)."""
        self._link.write(cmd.sensors(35))
        end = self.clock.now() + max(0.06, 0.03 * self.clock.scale)
        while self.clock.now() < end:
            if self._link.read():
                self._link.reset_input()
                return True
        return False

    def _run(self) -> None:
        backoff = self.cfg.backoff_initial_s
        while self._state != _CLOSED:
            if self._state == _DOWN:
                try:
                    self._handshake()
                except LinkError as e:
                    self._last_error = str(e)
                    self._link.close()
                    with self._cond:
                        if self._state != _CLOSED:
                            self._cond.wait(backoff / self.clock.scale)
                    backoff = min(2 * backoff, self.cfg.backoff_max_s)
                    continue
            try:
                data = self._link.read()
            except LinkError as e:
                self._lost(str(e))
                continue
            if data:
                for fr in self._consume(data):
                    self._on_frame(fr)
                    backoff = self.cfg.backoff_initial_s
                self._log_bad_bytes()
            self._check_timers()
        self._link.close()

    def _log_bad_bytes(self) -> None:
        """One warning per 5 s (robot time) at most while bad frames or skipped bytes appear."""
        st = self._parser.stats
        bad = (st.bad_frames, st.skipped_bytes)
        now = self.clock.now()
        if bad != self._bad_logged and now - self._bad_log_t >= 5.0:
            log.warning(
                "%s: %d bad frames (%d bad checksum), %d bytes skipped so far",
                self.port, st.bad_frames, st.bad_checksum, st.skipped_bytes,
            )  # fmt: skip
            self._bad_logged, self._bad_log_t = bad, now

    def _consume(self, data: bytes) -> list[StreamFrame]:
        with self._cond:
            if self._raw is not None:
                self._raw += data
                self._cond.notify_all()
                return []
        return self._parser.feed_bytes(data)

    def _on_frame(self, fr: StreamFrame) -> bool:
        now = self.clock.now()
        stop: str | None = None
        with self._cond:
            if self._state == _CLOSED:
                return False
            first = self._state == _HANDSHAKE
            prev = self._sensors
            self._seq += 1
            cur = from_values(fr.values, now, self._seq, prev)
            self._odom, ok = update(self._odom, cur.left_raw, cur.right_raw, self.geometry)
            if not ok:
                self._n["glitches"] += 1
                log.warning("encoder jump (robot reset?): odometry re-anchored")
            self._sensors = cur
            self._last_frame_t = now
            if first:
                # Up only once the robot reports the wanted mode: frames sent before the
                # handshake's mode command took effect are not yet "the robot as configured".
                if (
                    self._wanted_mode in (p.Mode.SAFE, p.Mode.FULL)
                    and cur.mode != self._wanted_mode
                ):
                    self._cond.notify_all()
                    return False
                self._state = _UP
                if self._n["losses"]:
                    self._n["reconnects"] += 1
            moving = self._motion is not None or self._wheels != (0, 0)
            if moving and not first:
                stop = stop_reason(prev, cur, self._wanted_mode)
            if stop is not None:
                self._safety = stop
                self._n["safety"] += 1
            self._cond.notify_all()
        if stop is not None:
            log.warning("safety stop on %s: %s", self.port, stop)
            self._quiet_stop()
        return first

    def _check_timers(self) -> None:
        now, sc = self.clock.now(), self.clock.scale
        trip = lost = False
        with self._cond:
            if self._state in (_UP, _HANDSHAKE):
                limit = max(self.cfg.link_timeout_s, self.cfg.link_timeout_min_wall_s * sc)
                lost = now - self._last_frame_t > limit and self._raw is None
            wd = max(self.cfg.watchdog_s, self.cfg.watchdog_min_wall_s * sc)
            if self._state == _UP and self._wheels != (0, 0) and now - self._last_cmd_t > wd:
                trip = True
                self._n["watchdog"] += 1
        if lost:
            self._lost(f"no sensor frame for {now - self._last_frame_t:.2f} s")
        elif trip:
            log.warning(
                "watchdog: no motion command for %.2f s, stopping the wheels", self.cfg.watchdog_s
            )
            self._quiet_stop()
