"""Userspace delay, jitter and reordering between the robot's processes and the veth (no netem).

    python -m tests.netrelay tcp  --listen 127.0.0.1:7700 --to 10.78.0.1:7700 --delay-ms 100
    python -m tests.netrelay udpm --outer-if 10.78.0.2 --delay-ms 100 --jitter-ms 30 --reorder 0.1

tcp: every chunk read from either side is written to the other `delay ± jitter` ms later; a byte
    stream keeps its order, so jitter only bunches chunks (TCP cannot be reordered by a relay).
udpm: the robot's LCM uses the inner group on its loopback (ttl=0); the relay forwards every
    datagram between that group and the project's group on the veth (ttl=1), each `delay ± jitter`
    ms later; with `--reorder P` a datagram is held back `--reorder-ms` more with probability P,
    so later ones overtake it. The relay ignores its own datagrams.
Both print `READY` once listening and run until killed. Probes for the lab's tests follow.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import random
import socket
import struct
import sys
import time

from tests.netlab import GROUP, INNER_GROUP, INNER_PORT, UDPM_PORT


def _hostport(s: str) -> tuple[str, int]:
    host, port = s.rsplit(":", 1)
    return host, int(port)


class Delay:
    def __init__(self, delay_ms: float, jitter_ms: float, seed: int) -> None:
        self.delay_s, self.jitter_s = delay_ms / 1e3, jitter_ms / 1e3
        self.rng = random.Random(seed)

    def draw(self) -> float:
        return max(0.0, self.delay_s + self.rng.uniform(-self.jitter_s, self.jitter_s))


async def _pump(r: asyncio.StreamReader, w: asyncio.StreamWriter, d: Delay) -> None:
    loop = asyncio.get_running_loop()
    last_due = 0.0
    q: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def writer() -> None:
        while True:
            due, data = await q.get()
            if not data:
                break
            await asyncio.sleep(max(0.0, due - loop.time()))
            w.write(data)
            await w.drain()
        w.close()

    task = asyncio.create_task(writer())
    try:
        while data := await r.read(65536):
            last_due = max(last_due, loop.time() + d.draw())  # a stream keeps its order
            q.put_nowait((last_due, data))
    except OSError:
        pass
    q.put_nowait((last_due, b""))
    with contextlib.suppress(OSError):
        await task


async def tcp_relay(listen: str, to: str, d: Delay) -> None:
    host, port = _hostport(to)

    async def handle(cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        try:
            ur, uw = await asyncio.open_connection(host, port)
        except OSError:
            cw.close()
            return
        await asyncio.gather(_pump(cr, uw, d), _pump(ur, cw, d))

    lhost, lport = _hostport(listen)
    server = await asyncio.start_server(handle, lhost, lport)
    print("READY", flush=True)
    async with server:
        await server.serve_forever()


def _mcast_recv(group: str, port: int, iface: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind((group, port))  # only this group's datagrams
    mreq = struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton(iface))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
    s.setblocking(False)
    return s


def _mcast_send(iface: str, ttl: int, loop: bool) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(iface))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1 if loop else 0)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 << 20)
    s.bind((iface, 0))
    return s


async def udpm_relay(outer_if: str, d: Delay, reorder: float, reorder_ms: float) -> None:
    loop = asyncio.get_running_loop()
    inner_rx = _mcast_recv(INNER_GROUP, INNER_PORT, "127.0.0.1")
    outer_rx = _mcast_recv(GROUP, UDPM_PORT, outer_if)
    inner_tx = _mcast_send("127.0.0.1", 0, loop=True)  # robot's loopback only
    outer_tx = _mcast_send(outer_if, 1, loop=False)  # one hop: the veth
    own = {inner_tx.getsockname(), outer_tx.getsockname()}
    routes = {
        inner_rx: (outer_tx, (GROUP, UDPM_PORT)),
        outer_rx: (inner_tx, (INNER_GROUP, INNER_PORT)),
    }

    def readable(rx: socket.socket) -> None:
        tx, dest = routes[rx]
        while True:
            try:
                data, src = rx.recvfrom(70000)
            except BlockingIOError:
                return
            if src in own:
                continue
            extra = reorder_ms / 1e3 if reorder and d.rng.random() < reorder else 0.0
            loop.call_later(d.draw() + extra, tx.sendto, data, dest)

    for rx in routes:
        loop.add_reader(rx.fileno(), readable, rx)
    print("READY", flush=True)
    await asyncio.Event().wait()


# --- probes (for tests/test_netlab.py) ---------------------------------------------------------
def udp_send(dest: str, count: int, size: int, rate_hz: float, ttl: int) -> None:
    """Datagrams numbered 0..count-1 (with the send time) to a unicast or multicast address."""
    host, port = _hostport(dest)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
    t0 = time.monotonic()
    for i in range(count):
        s.sendto(struct.pack("!Id", i, time.time()).ljust(size, b"x"), (host, port))
        if rate_hz:
            time.sleep(max(0.0, t0 + (i + 1) / rate_hz - time.monotonic()))
    print(json.dumps({"sent": count}), flush=True)


def udp_recv(bind: str, group: str, iface: str, idle_s: float, first_s: float) -> None:
    """Receive until `idle_s` passes without a datagram (`first_s` before the first one); print
    counts, order and delays."""
    host, port = _hostport(bind)
    if group:
        s = _mcast_recv(group, port, iface)
        s.setblocking(True)
    else:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        s.bind((host, port))
    print("READY", flush=True)
    seqs: list[int] = []
    delays: list[float] = []
    s.settimeout(first_s)
    try:
        while True:
            data = s.recv(70000)
            seq, sent = struct.unpack("!Id", data[:12])
            seqs.append(seq)
            delays.append(time.time() - sent)  # same host clock: both namespaces share it
            s.settimeout(idle_s)
    except TimeoutError:
        pass
    late = sum(1 for a, b in itertools.pairwise(seqs) if b < a)
    print(json.dumps({"received": len(seqs), "unique": len(set(seqs)), "out_of_order": late,
                      "delay_min_s": min(delays, default=0.0),
                      "delay_mean_s": sum(delays) / max(len(delays), 1)}), flush=True)  # fmt: skip


def tcp_echo(bind: str) -> None:
    host, port = _hostport(bind)
    srv = socket.create_server((host, port))
    print("READY", flush=True)
    while True:
        conn, _ = srv.accept()
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)


def tcp_sink(bind: str) -> None:
    """Accept one connection, read it to its end, print bytes and seconds (first to last byte)."""
    host, port = _hostport(bind)
    srv = socket.create_server((host, port))
    print("READY", flush=True)
    conn, _ = srv.accept()
    n, t0, t1 = 0, 0.0, 0.0
    with conn:
        while data := conn.recv(65536):
            if not n:
                t0 = time.monotonic()
            n += len(data)
            t1 = time.monotonic()
    print(json.dumps({"bytes": n, "seconds": t1 - t0}), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.netrelay", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("tcp", "udpm"):
        p = sub.add_parser(name)
        p.add_argument("--delay-ms", type=float, default=0.0)
        p.add_argument("--jitter-ms", type=float, default=0.0)
        p.add_argument("--seed", type=int, default=0)
        if name == "tcp":
            p.add_argument("--listen", required=True)
            p.add_argument("--to", required=True)
        else:
            p.add_argument("--outer-if", required=True, help="the robot's veth address")
            p.add_argument("--reorder", type=float, default=0.0, help="probability")
            p.add_argument("--reorder-ms", type=float, default=50.0)
    p = sub.add_parser("udp-send")
    p.add_argument("dest")
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--size", type=int, default=100)
    p.add_argument("--rate-hz", type=float, default=0.0)
    p.add_argument("--ttl", type=int, default=1)
    p = sub.add_parser("udp-recv")
    p.add_argument("bind")
    p.add_argument("--group", default="")
    p.add_argument("--iface", default="0.0.0.0")
    p.add_argument("--idle-s", type=float, default=1.0)
    p.add_argument("--first-s", type=float, default=5.0)
    sub.add_parser("tcp-echo").add_argument("bind")
    sub.add_parser("tcp-sink").add_argument("bind")
    a = ap.parse_args(argv)
    if a.cmd in ("tcp", "udpm"):
        d = Delay(a.delay_ms, a.jitter_ms, a.seed)
        coro = (
            tcp_relay(a.listen, a.to, d)
            if a.cmd == "tcp"
            else udpm_relay(a.outer_if, d, a.reorder, a.reorder_ms)
        )
        with contextlib.suppress(KeyboardInterrupt):
            asyncio.run(coro)
    elif a.cmd == "udp-send":
        udp_send(a.dest, a.count, a.size, a.rate_hz, a.ttl)
    elif a.cmd == "udp-recv":
        udp_recv(a.bind, a.group, a.iface, a.idle_s, a.first_s)
    elif a.cmd == "tcp-echo":
        tcp_echo(a.bind)
    else:
        tcp_sink(a.bind)
    return 0


if __name__ == "__main__":
    sys.exit(main())
