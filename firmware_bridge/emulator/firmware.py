"""A Create 2 firmware model: OI command parser, modes, sensors and the 15 ms stream (no I/O).

`Firmware.receive(bytes)` consumes host bytes (any split) and returns the immediate replies;
`Firmware.step(dt)` advances the physics by one stream period and returns the stream frame due.
Every opcode of the specification is parsed with its correct length; commands the model only
acknowledges (LEDs, songs, cleaning modes, schedules, ...) update state that the sensor packets
report where the specification says so (song number/playing, OI mode, requested speeds).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from firmware_bridge.emulator.kinematics import (
    BaseModel,
    BaseState,
    encoder_reading,
    step,
    to_signed16,
)
from firmware_bridge.oi import protocol as p
from firmware_bridge.oi.commands import encode_packet_data, encode_stream_frame

log = logging.getLogger(__name__)

RESET_BANNER = b"bl-start\r\nemulated Create 2 (robocloud firmware_bridge)\r\n2016-08-10-OI\r\n"


@dataclass
class Faults:
    """Sensor conditions injected by tests (sim-time expiry; None = until cleared)."""

    bump_bits: int = 0
    bump_until: float | None = None
    drop_bits: int = 0
    drop_until: float | None = None


@dataclass
class Firmware:
    """The firmware state machine. Not thread-safe: the emulator serialises access with a lock."""

    model: BaseModel
    rng: np.random.Generator
    base: BaseState = field(default_factory=BaseState)
    mode: p.Mode = p.Mode.OFF
    sim_time: float = 0.0
    baud_bps: int = p.BAUD_DEFAULT
    stream_ids: tuple[int, ...] = ()
    stream_paused: bool = False
    faults: Faults = field(default_factory=Faults)
    counters: Counter[str] = field(default_factory=Counter)
    songs: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    song_number: int = 0
    song_until: float = -1.0
    acked: dict[str, bytes] = field(default_factory=dict)  # last data of acknowledge-only commands
    req_velocity: int = 0
    req_radius: int = 0
    battery_mah: float = 2500.0
    battery_capacity_mah: float = 2696.0
    charge_rate_ma: float = 1500.0  # on the dock, in Passive mode
    dock_xy: tuple[float, float] = (0.0, 0.0)  # true position of the home base
    seeking: bool = False  # Seek Dock (143) running: the firmware drives itself home
    _op: int | None = None
    _data: bytearray = field(default_factory=bytearray)
    _dist_mm: float = 0.0
    _angle_deg: float = 0.0

    # ---------------------------------------------------------------- host -> robot bytes
    def receive(self, data: bytes) -> bytes:
        """Consume host bytes; return what the robot answers at once (sensor data, banner)."""
        out = bytearray()
        for b in data:
            self.counters["bytes_in"] += 1
            if self._op is None:
                if b not in p.COMMANDS:
                    self.counters["unknown_opcode"] += 1
                    log.debug("emulator: ignoring unknown opcode %d", b)
                    continue
                self._op = b
                self._data.clear()
            else:
                self._data.append(b)
            need = p.command_data_len(self._op, bytes(self._data))
            if need is not None and len(self._data) >= need:
                op, args = self._op, bytes(self._data)
                self._op = None
                self._data.clear()
                out += self._execute(op, args)
        return bytes(out)

    def _execute(self, op: int, d: bytes) -> bytes:
        spec = p.COMMANDS[op]
        self.counters[f"op_{op}"] += 1
        if self.mode not in spec.modes:
            self.counters["ignored_in_mode"] += 1
            log.debug("emulator: opcode %d ignored in mode %s", op, self.mode.name)
            return b""
        o = p.Opcode
        if op == o.START:
            self._set_mode(p.Mode.PASSIVE)
        elif op in (o.SAFE, o.CONTROL):
            self._set_mode(p.Mode.SAFE)
        elif op == o.FULL:
            self._set_mode(p.Mode.FULL)
        elif op == o.SEEK_DOCK:
            self._set_mode(p.Mode.PASSIVE)
            self.seeking = True
            self.counters["seek_dock"] += 1
        elif op in (o.POWER, o.SPOT, o.CLEAN, o.MAX):
            self._set_mode(
                p.Mode.PASSIVE
            )  # cleaning behaviours are not modelled: the base stays put
            self.acked[o(op).name] = d
        elif op == o.STOP:
            self._set_mode(p.Mode.OFF)
            self.stream_ids = ()
        elif op == o.RESET:
            self._reset()
            return RESET_BANNER
        elif op == o.BAUD:
            if d[0] in p.BAUD_CODES:
                self.baud_bps = p.BAUD_CODES[d[0]]
        elif op == o.DRIVE:
            self._drive(int.from_bytes(d[0:2], "big", signed=True), d[2:4])
        elif op == o.DRIVE_DIRECT:
            right = int.from_bytes(d[0:2], "big", signed=True)
            left = int.from_bytes(d[2:4], "big", signed=True)
            self._set_wheels(right, left)
            self.req_velocity, self.req_radius = (right + left) // 2, 0
        elif op == o.DRIVE_PWM:
            right = int.from_bytes(d[0:2], "big", signed=True)
            left = int.from_bytes(d[2:4], "big", signed=True)
            self._set_wheels(right * 500 / 255, left * 500 / 255)
        elif op == o.SONG:
            notes = [(d[2 + 2 * i], d[3 + 2 * i]) for i in range(d[1])]
            self.songs[d[0]] = notes
        elif op == o.PLAY:
            if d[0] in self.songs:
                self.song_number = d[0]
                self.song_until = self.sim_time + sum(n[1] for n in self.songs[d[0]]) / 64.0
        elif op == o.SENSORS:
            return self._answer([d[0]])
        elif op == o.QUERY_LIST:
            return self._answer(list(d[1:]))
        elif op == o.STREAM:
            self._start_stream(list(d[1:]))
        elif op == o.PAUSE_RESUME_STREAM:
            self.stream_paused = d[0] == 0
        else:  # LEDs, motors, digit LEDs, buttons, schedule, day/time: acknowledged, state kept
            self.acked[o(op).name] = d
        return b""

    def power_cycle(self) -> bytes:
        """A reboot from outside the OI (battery out and in): parser cleared; returns the banner."""
        self._op = None
        self._data.clear()
        self._reset()
        return RESET_BANNER

    def _set_mode(self, mode: p.Mode) -> None:
        self.seeking = False  # any mode command ends the docking behaviour
        if mode in (p.Mode.OFF, p.Mode.PASSIVE):
            self._set_wheels(0, 0)
        self.mode = mode

    def _reset(self) -> None:
        self._set_mode(p.Mode.OFF)
        self.stream_ids = ()
        self.stream_paused = False
        self.base.ticks_left = self.base.ticks_right = 0.0
        self.counters["resets"] += 1

    def _set_wheels(self, right_mm_s: float, left_mm_s: float) -> None:
        lim = p.MAX_WHEEL_MM_S
        self.base.cmd_right = max(-lim, min(lim, right_mm_s)) / 1000.0
        self.base.cmd_left = max(-lim, min(lim, left_mm_s)) / 1000.0

    def _drive(self, velocity: int, radius_raw: bytes) -> None:
        v = max(-500, min(500, velocity))
        r_unsigned = int.from_bytes(radius_raw, "big", signed=False)
        r = int.from_bytes(radius_raw, "big", signed=True)
        self.req_velocity, self.req_radius = v, r
        if r_unsigned in (p.RADIUS_STRAIGHT, p.RADIUS_STRAIGHT_ALT) or r == 0:
            # radius 0 has no turn centre; it is taken as straight, like the special values
            self._set_wheels(v, v)
        elif r == p.RADIUS_SPIN_CCW:
            self._set_wheels(v, -v)
        elif r == p.RADIUS_SPIN_CW:
            self._set_wheels(-v, v)
        else:
            r = max(-p.MAX_RADIUS_MM, min(p.MAX_RADIUS_MM, r))
            half = 500.0 * self.model.geometry.wheel_base_m
            right, left = v * (r + half) / r, v * (r - half) / r
            peak = max(abs(right), abs(left))
            k = 500.0 / peak if peak > 500.0 else 1.0
            self._set_wheels(right * k, left * k)

    def _start_stream(self, ids: list[int]) -> None:
        known = [i for i in ids if p.is_known_packet(i)]
        self.counters["unknown_packet"] += len(ids) - len(known)
        self.stream_ids = tuple(known)
        self.stream_paused = False
        size = 3 + sum(1 + p.packet_size(i) for i in known)
        budget = self.baud_bps / 10 * p.STREAM_PERIOD_S  # 8N1: 10 bits per byte
        if size > budget:
            # The real robot's stream corrupts when a frame does not fit its 15 ms slot.
            self.counters["stream_over_budget"] += 1
            log.warning(
                "emulator: stream frame of %d bytes exceeds %.0f bytes per 15 ms", size, budget
            )

    # ---------------------------------------------------------------- sensors
    def _answer(self, ids: list[int]) -> bytes:
        known = [i for i in ids if p.is_known_packet(i)]
        self.counters["unknown_packet"] += len(ids) - len(known)
        values = self.sensor_values(known)
        return b"".join(encode_packet_data(i, values) for i in known)

    def sensor_values(self, ids: list[int] | tuple[int, ...]) -> dict[int, int]:
        """Current values of every single packet that `ids` (singles or groups) need."""
        need = {m for i in ids for m in p.members(i)}
        b = self.base
        mm = 1000.0
        v: dict[int, int] = {}
        if 7 in need:
            v[7] = self.faults.bump_bits | self.faults.drop_bits
        if 19 in need:  # "since last requested": the fraction is lost, as on the real robot
            v[19] = int(self._dist_mm)
            self._dist_mm = 0.0
        if 20 in need:
            v[20] = int(self._angle_deg)
            self._angle_deg = 0.0
        current = -int(180 + 900 * (abs(b.v_left) + abs(b.v_right)))
        cap = self.battery_capacity_mah
        charging = self.charging
        if charging:
            current = int(self.charge_rate_ma)
        state = (2 if self.battery_mah < cap else 3) if charging else 0
        v.update({17: 0, 18: 0, 21: state, 22: int(14000 + 2400 * self.battery_mah / cap),
                  23: current, 24: 27, 25: int(self.battery_mah), 26: int(cap),
                  34: 2 if self.docked else 0, 35: int(self.mode),
                  36: self.song_number, 37: int(self.sim_time < self.song_until),
                  38: len(self.stream_ids), 39: self.req_velocity, 40: self.req_radius,
                  41: round(b.cmd_right * mm), 42: round(b.cmd_left * mm),
                  54: int(abs(b.v_left) * 600), 55: int(abs(b.v_right) * 600)})  # fmt: skip
        if 43 in need:
            v[43] = to_signed16(encoder_reading(b.ticks_left, self.model, self.rng))
        if 44 in need:
            v[44] = to_signed16(encoder_reading(b.ticks_right, self.model, self.rng))
        return v

    # ---------------------------------------------------------------- battery and dock
    @property
    def docked(self) -> bool:
        """On the home base: within 5 cm of the dock position."""
        b = self.base
        return math.hypot(b.x - self.dock_xy[0], b.y - self.dock_xy[1]) < 0.05

    @property
    def charging(self) -> bool:
        """The real robot charges on the dock only while the OI is Passive (not Safe/Full)."""
        return self.docked and not self.seeking and self.mode == p.Mode.PASSIVE

    def _seek_step(self) -> None:
        """The firmware's own drive home (the real robot follows the dock's IR beacons; here a
        straight line: turn to face the dock, drive at <= 0.25 m/s steering onto it)."""
        b = self.base
        dx, dy = self.dock_xy[0] - b.x, self.dock_xy[1] - b.y
        dist = math.hypot(dx, dy)
        if dist < 0.03:
            self._set_wheels(0, 0)
            self.seeking = False
            self.counters["docked"] += 1
            return
        err = math.remainder(math.atan2(dy, dx) - b.theta, math.tau)
        if abs(err) > 0.2:
            w = 150.0 if err > 0 else -150.0
            self._set_wheels(w, -w)
            return
        v = 1000.0 * min(0.25, max(0.04, dist))
        self._set_wheels(v + 300.0 * err, v - 300.0 * err)

    # ---------------------------------------------------------------- time
    def step(self, dt: float = p.STREAM_PERIOD_S) -> bytes:
        """Advance dt seconds of emulated time; return the stream frame due (or b"")."""
        self.sim_time += dt
        f = self.faults
        if f.bump_until is not None and self.sim_time >= f.bump_until:
            f.bump_bits, f.bump_until = 0, None
        if f.drop_until is not None and self.sim_time >= f.drop_until:
            f.drop_bits, f.drop_until = 0, None
        if f.drop_bits and self.mode == p.Mode.SAFE:
            # Safe mode: a wheel drop stops the motors and drops the OI to Passive.
            self._set_mode(p.Mode.PASSIVE)
            self.counters["safe_mode_trips"] += 1
        if self.seeking:
            self._seek_step()
        ds, dth = step(self.base, self.model, dt, self.rng)
        self._dist_mm += ds * 1000.0
        self._angle_deg += math.degrees(dth)
        # drain (A x s / 3.6 = mAh): 0.18 A at rest, + 0.9 A per m/s of motion; charge on the dock
        self.battery_mah = max(0.0, self.battery_mah - (0.18 + 0.9 * abs(ds) / dt) * dt / 3.6)
        if self.charging:
            self.battery_mah = min(
                self.battery_capacity_mah, self.battery_mah + self.charge_rate_ma / 1000 * dt / 3.6
            )
        if not self.stream_ids or self.stream_paused or self.mode == p.Mode.OFF:
            return b""
        self.counters["frames_out"] += 1
        return encode_stream_frame(self.stream_ids, self.sensor_values(self.stream_ids))
