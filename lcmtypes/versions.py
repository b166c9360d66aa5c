"""Wire-protocol revisions: which one this build speaks, and recognising the others.

`PROTOCOL` is `header_t.PROTOCOL` of the generated bindings (the schemas are the source of
truth). A peer of another revision is refused, with one log line per peer and revision saying
who speaks what (`Bus` calls `Refusals.check_decoded` / `Refusals.check_undecodable`):

- an older peer's messages no longer decode (LCM's fingerprint of every type changed with
  header_t): their 8-byte fingerprint is looked up in `HISTORY`, the fingerprints of every earlier
  revision, recorded here when a revision is made;
- a newer peer whose messages still decode (types it left unchanged) carries its revision in
  `header.protocol`.

The robot id is read without decoding: it is the first field of header_t in every revision, so
it sits at byte 8 of every message (int32 length counting the NUL, bytes, NUL).
"""

from __future__ import annotations

import logging
import struct
from collections import Counter
from dataclasses import dataclass
from typing import Any

from lcmtypes import robocloud as rc

PROTOCOL: int = int(rc.header_t.PROTOCOL)

# revision -> {type name: LCM packed fingerprint}, for every revision before PROTOCOL
HISTORY: dict[int, dict[str, int]] = {
    1: {
        "view_t": 0xFCD60E53D6E4A0C5,
        "view_ack_t": 0x74371B3640C65D94,
        "result_t": 0x87A2F91C32EE456E,
        "image_t": 0x47085010CC183F53,
        "scan_t": 0x836D7D65DB770406,
        "pose_t": 0x54715F27BC1F5D70,
        "status_t": 0x6E84BC27D091EA07,
        "map_object_t": 0xB8F5AB4FAB9351A0,
    },
    # revision 3 changed scan_t only (the column model); the other types kept revision 2's
    # fingerprints, so a revision-2 peer's other messages decode and are refused by their header
    2: {
        "scan_t": 0x0E04FFB31FB42407,
    },
}
_BY_FINGERPRINT: dict[int, tuple[int, str]] = {
    fp: (rev, name) for rev, types in HISTORY.items() for name, fp in types.items()
}
MAX_ID = 256  # bytes of a robot id read from an undecodable message


@dataclass(frozen=True)
class Foreign:
    """What an undecodable message says about its sender."""

    protocol: int | None  # None: not a fingerprint of any known revision
    type_name: str
    robot_id: str


def fingerprint(data: bytes) -> int | None:
    return int.from_bytes(data[:8], "big") if len(data) >= 8 else None


def robot_id_of(data: bytes) -> str:
    """The header's robot id at byte 8, or "?" when the bytes do not hold one."""
    if len(data) < 12:
        return "?"
    (n,) = struct.unpack_from(">i", data, 8)
    if not 1 <= n <= MAX_ID or len(data) < 12 + n:
        return "?"
    return data[12 : 12 + n - 1].decode("utf-8", "replace")


def identify(data: bytes) -> Foreign | None:
    """The revision and type of a message from another revision, None when unknown."""
    fp = fingerprint(data)
    known = _BY_FINGERPRINT.get(fp) if fp is not None else None
    if known is None:
        return None
    return Foreign(known[0], known[1], robot_id_of(data))


def stamp(msg: Any) -> None:
    """Set the sender's protocol revision in `msg.header` (when the message has one)."""
    header = getattr(msg, "header", None)
    if isinstance(header, rc.header_t):
        header.protocol = PROTOCOL


class Refusals:
    """Counts refused messages and logs one line per (peer, revision) — not one per message."""

    def __init__(self, role: str, log: logging.Logger) -> None:
        self.role = role  # "edge", "agent" or anything else (log wording only)
        self.peer_word = {"edge": "robot", "agent": "edge"}.get(role, "peer")
        self.log = log
        self.refused: Counter[tuple[str, int]] = Counter()  # (peer, revision) -> messages

    def _refuse(self, channel: str, peer: str, revision: int, what: str) -> None:
        key = (peer, revision)
        if key not in self.refused:
            self.log.error(
                "%s: %s speaks protocol v%d, this %s speaks v%d: its messages are refused "
                "(upgrade one end; %s)",
                channel, peer, revision, self.role, PROTOCOL, what,
            )  # fmt: skip
        self.refused[key] += 1

    def check_decoded(self, channel: str, msg: Any) -> bool:
        """True when `msg` (decoded) comes from a peer of this revision."""
        header = getattr(msg, "header", None)
        if not isinstance(header, rc.header_t) or int(header.protocol) == PROTOCOL:
            return True
        peer = str(header.sender_id or header.robot_id) or "?"
        self._refuse(channel, f"{self.peer_word} '{peer}'", int(header.protocol), "header.protocol")
        return False

    def check_undecodable(self, channel: str, data: bytes) -> bool:
        """True when `data` is a message of another known revision (refused and logged)."""
        foreign = identify(data)
        if foreign is None:
            return False
        # rev. 1 headers name the robot (sender or addressee), not the sending edge
        peer = f"{self.peer_word} (robot_id '{foreign.robot_id}')"
        what = f"a v{foreign.protocol} {foreign.type_name}"
        self._refuse(channel, peer, foreign.protocol or 0, what)
        return True
