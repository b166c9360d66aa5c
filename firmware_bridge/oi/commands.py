"""Byte encoding of OI commands and of sensor-stream frames (pure functions, no I/O).

Speeds are mm/s and radii mm as the OI wants them; out-of-range values are clamped to the
specified ranges (Drive: velocity -500..500 mm/s, radius -2000..2000 mm or a special value).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from firmware_bridge.oi import protocol as p


def _clamp(v: float, lo: int, hi: int) -> int:
    return int(min(max(round(v), lo), hi))


def _s16(v: int) -> bytes:
    return int(v).to_bytes(2, "big", signed=True)


def start() -> bytes:
    """Start (128): opens the OI; the robot enters Passive mode."""
    return bytes([p.Opcode.START])


def safe() -> bytes:
    """Safe (131): full control, but the robot stops on cliff, wheel drop or charger."""
    return bytes([p.Opcode.SAFE])


def full() -> bytes:
    """Full (132): full control, no firmware safety reactions."""
    return bytes([p.Opcode.FULL])


def seek_dock() -> bytes:
    """Seek Dock (143): the robot drives itself to its home base (OI goes Passive, where it
    charges)."""
    return bytes([p.Opcode.SEEK_DOCK])


def stop_oi() -> bytes:
    """Stop (173): closes the OI; streams stop, the robot enters Off mode."""
    return bytes([p.Opcode.STOP])


def reset() -> bytes:
    """Reset (7): reboots the robot as if the battery had been reinserted."""
    return bytes([p.Opcode.RESET])


def baud(code: int) -> bytes:
    """Baud (129): code 0..11 (see `protocol.BAUD_CODES`); 11 = 115200 bps."""
    if code not in p.BAUD_CODES:
        raise ValueError(f"baud code {code} not in 0..11")
    return bytes([p.Opcode.BAUD, code])


def baud_code(bps: int) -> int:
    """The baud code of a bit rate; ValueError if the OI does not support it."""
    for code, rate in p.BAUD_CODES.items():
        if rate == bps:
            return code
    raise ValueError(f"the OI has no baud code for {bps} bps")


def drive(velocity_mm_s: float, radius_mm: int) -> bytes:
    """Drive (137): velocity -500..500 mm/s, radius -2000..2000 mm, or a special radius.

    Special radii: `RADIUS_STRAIGHT` (32768) / `RADIUS_STRAIGHT_ALT` (32767) straight,
    -1 spin clockwise, +1 spin counter-clockwise. Positive radii turn left.
    """
    v = _clamp(velocity_mm_s, -p.MAX_WHEEL_MM_S, p.MAX_WHEEL_MM_S)
    if radius_mm in (p.RADIUS_STRAIGHT, p.RADIUS_STRAIGHT_ALT):
        r_bytes = int(radius_mm).to_bytes(2, "big", signed=False)
    else:
        r_bytes = _s16(_clamp(radius_mm, -p.MAX_RADIUS_MM, p.MAX_RADIUS_MM))
    return bytes([p.Opcode.DRIVE]) + _s16(v) + r_bytes


def drive_direct(right_mm_s: float, left_mm_s: float) -> bytes:
    """Drive Direct (145): RIGHT wheel first, then left; each -500..500 mm/s."""
    r = _clamp(right_mm_s, -p.MAX_WHEEL_MM_S, p.MAX_WHEEL_MM_S)
    left = _clamp(left_mm_s, -p.MAX_WHEEL_MM_S, p.MAX_WHEEL_MM_S)
    return bytes([p.Opcode.DRIVE_DIRECT]) + _s16(r) + _s16(left)


def _check_ids(ids: Sequence[int]) -> None:
    for pid in ids:
        if not p.is_known_packet(pid):
            raise ValueError(f"unknown sensor packet id {pid}")


def sensors(pid: int) -> bytes:
    """Sensors (142): ask once for packet or group `pid`; the reply is its raw data bytes."""
    _check_ids([pid])
    return bytes([p.Opcode.SENSORS, pid])


def query_list(ids: Sequence[int]) -> bytes:
    """Query List (149): ask once for several packets; the reply is their data concatenated."""
    _check_ids(ids)
    if not 1 <= len(ids) <= 255:
        raise ValueError("query list needs 1..255 packet ids")
    return bytes([p.Opcode.QUERY_LIST, len(ids), *ids])


def stream(ids: Sequence[int]) -> bytes:
    """Stream (148): send these packets every 15 ms as `19, n, (id, data)..., checksum`."""
    _check_ids(ids)
    if len(ids) > 255:
        raise ValueError("stream takes at most 255 packet ids")
    return bytes([p.Opcode.STREAM, len(ids), *ids])


def pause_resume_stream(resume: bool) -> bytes:
    """Pause/Resume Stream (150): 0 pauses, 1 resumes the stream last requested."""
    return bytes([p.Opcode.PAUSE_RESUME_STREAM, 1 if resume else 0])


def leds(bits: int, power_color: int, power_intensity: int) -> bytes:
    """LEDs (139): LED bits 0..15, power LED colour 0 green..255 red, intensity 0..255."""
    return bytes([p.Opcode.LEDS, bits & 0xFF, power_color & 0xFF, power_intensity & 0xFF])


def song(number: int, notes: Sequence[tuple[int, int]]) -> bytes:
    """Song (140): song 0..4, 1..16 (MIDI note 31..127, duration in 1/64 s) pairs."""
    if not 1 <= len(notes) <= 16:
        raise ValueError("a song has 1..16 notes")
    flat = [b for note, dur in notes for b in (note & 0xFF, dur & 0xFF)]
    return bytes([p.Opcode.SONG, number & 0xFF, len(notes), *flat])


def checksum(data: Iterable[int]) -> int:
    """The byte that makes the low byte of sum(data + checksum) zero."""
    return (-sum(data)) & 0xFF


def encode_packet_data(pid: int, values: Mapping[int, int]) -> bytes:
    """Data bytes of packet or group `pid`, taking each single packet's value from `values`."""
    return b"".join(p.PACKETS[m].encode(values.get(m, 0)) for m in p.members(pid))


def encode_stream_frame(ids: Sequence[int], values: Mapping[int, int]) -> bytes:
    """A complete stream frame: 19, n, (id, data)..., checksum, with n the bytes between."""
    body = b"".join(bytes([pid]) + encode_packet_data(pid, values) for pid in ids)
    if len(body) > 255:
        raise ValueError(f"stream frame body of {len(body)} bytes does not fit one length byte")
    head = bytes([p.STREAM_HEADER, len(body)]) + body
    return head + bytes([checksum(head)])


def decode_packet_data(pid: int, raw: bytes) -> dict[int, int]:
    """Values of the single packets in the data of packet or group `pid` (len(raw) must match)."""
    if len(raw) != p.packet_size(pid):
        raise ValueError(f"packet {pid} needs {p.packet_size(pid)} bytes, got {len(raw)}")
    out: dict[int, int] = {}
    at = 0
    for m in p.members(pid):
        spec = p.PACKETS[m]
        out[m] = spec.decode(raw[at : at + spec.size])
        at += spec.size
    return out
