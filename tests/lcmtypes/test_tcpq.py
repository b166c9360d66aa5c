"""Two processes over tcpq:// through the loopback hub: 1000 x 100 KB unpaced, none lost."""

from __future__ import annotations

from pathlib import Path

from lcmtypes.transport import ensure_hub
from tests.lcmtypes.multiproc import exchange


def test_hub_listens_on_loopback_only(hub_url: str) -> None:
    port = int(hub_url.rsplit(":", 1)[1])
    out = Path("/proc/net/tcp").read_text().splitlines()[1:]
    listening = [line.split()[1] for line in out if line.split()[3] == "0A"]
    mine = [addr for addr in listening if int(addr.split(":")[1], 16) == port]
    assert mine == ["0100007F:" + f"{port:04X}"]


def test_ensure_hub_reuses_a_running_hub(hub_url: str) -> None:
    assert ensure_hub(hub_url) is None


def test_thousand_large_messages_unpaced_none_lost(hub_url: str) -> None:
    got, sent = exchange(hub_url, count=1000, rate_hz=0, size=100_000)
    assert sent["sent"] == 1000
    assert got == {"received": 1000, "in_order": True, "unique": 1000, "rejected": 0}


def test_bus_turns_nagle_off_on_its_tcpq_socket(hub_url: str) -> None:
    """LCM's tcpq client leaves Nagle on: a message's tail then waits for the hub's delayed ACK
    (a ping through the hub measured 44 ms p50, 0.07 ms with TCP_NODELAY; docs/scale.md)."""
    import os
    import socket

    import lcm

    from lcmtypes.transport import Bus

    def nodelay(fd: int) -> int:
        s = socket.socket(fileno=os.dup(fd))
        try:
            return int(s.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
        finally:
            s.close()

    raw = lcm.LCM(hub_url)
    assert nodelay(raw.fileno()) == 0  # LCM's own default (what the Bus fixes)
    bus = Bus(hub_url)
    assert nodelay(bus.fileno()) == 1
    bus.close()
