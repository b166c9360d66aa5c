"""A loopback-first TCP hub speaking LCM's `tcpq://` protocol, whose clients cannot stall it.

LCM's `tcpq://host:port` provider connects to a hub that relays every published message to the
clients whose subscription regex matches the channel. LCM ships such a hub in Java
(`lcm.lcm.TCPService`), but it always binds every interface and has no limits. This hub speaks the
same wire protocol (read from LCM's TCPProvider: big-endian int32 words; client says MAGIC_CLIENT,
VERSION; server says MAGIC_SERVER, VERSION; then PUBLISH(channel, data) / SUBSCRIBE(regex) /
UNSUBSCRIBE(regex)) and binds the addresses it is given, 127.0.0.1 by default.

- **Nobody waits for a subscriber.** A publish is written straight into each matching client's
  socket buffer while that holds less than 256 KiB; beyond that it goes to the client's own
  bounded queue (bytes and messages), which the client's writer task drains. A publish never
  awaits a subscriber, so a publisher is never slowed by one. A subscriber whose queue is full
  loses the new message (`dropped`, logged with its address at most every 5 s); one whose socket
  takes nothing for `stall_timeout_s` is disconnected (`slow_disconnects`). A live reader keeps up
  and loses nothing; LCM's client reconnects by itself after a disconnect.
- **Linear-time matching** with RE2 and a route cache (`lcmtypes.hub_match`); channel names,
  patterns, messages and subscriptions per client are capped.
- **Access control** (`lcmtypes.hub_auth`): loopback clients are trusted; off-loopback clients must
  come from an allowed network and present a token.

    python -m lcmtypes.hub --host 127.0.0.1 --port 7700
    python -m lcmtypes.hub --host 192.168.1.10 --host 127.0.0.1 --allow 192.168.1.0/24 \
        --tokens /etc/robocloud/hub-tokens
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import struct
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

from lcmtypes.errors import WireError
from lcmtypes.hub_auth import (
    AUTH_PREFIX,
    AccessPolicy,
    AuthConfigError,
    is_loopback_host,
    load_tokens,
    new_token,
    parse_networks,
)
from lcmtypes.hub_match import Pattern, PatternError, Routes

log = logging.getLogger("lcmtypes.hub")

MAGIC_SERVER = 0x287617FA
MAGIC_CLIENT = 0x287617FB
VERSION = 0x0100
PUBLISH, SUBSCRIBE, UNSUBSCRIBE = 1, 2, 3
MAX_CHANNEL = 256  # bytes, channel names and patterns; LCM's own limit is 63 characters
MAX_DATA = 8 * 1024 * 1024  # bytes per message (default); larger claims close the connection
_HIGH_WATER = 256 * 1024  # bytes in a socket's buffer before a client's messages queue up
_WRITE_CHUNK = _HIGH_WATER  # bytes handed to a socket before waiting for it to drain
_DROP_LOG_EVERY_S = 5.0
_WARN_PER_S = 20  # client warnings (refusals, bad tokens, bad patterns) logged per second
STAT_KEYS = (
    "messages",
    "bytes",
    "delivered",
    "dropped",
    "slow_disconnects",
    "rejected",
    "patterns_rejected",
    "refused",
    "auth_ok",
    "auth_failures",
    "auth_timeouts",
    "log_suppressed",
)


@dataclass(frozen=True)
class HubLimits:
    """Per-client bounds. `max_message` must fit in `max_queue_bytes`."""

    max_queue_bytes: int = 16 * 1024 * 1024
    max_queue_messages: int = 10_000
    stall_timeout_s: float = 5.0
    max_message: int = MAX_DATA
    max_channel: int = MAX_CHANNEL
    max_subscriptions: int = 64
    max_clients: int = 1024  # one connection per robot of a fleet (docs/scale.md)

    def __post_init__(self) -> None:
        if not 0 < self.max_message <= self.max_queue_bytes:
            raise WireError("hub: max_message must be in (0, max_queue_bytes]")
        if self.max_queue_messages < 1 or self.max_subscriptions < 1 or self.max_clients < 1:
            raise WireError("hub: queue, subscription and client limits must be >= 1")
        if not 0.05 <= self.stall_timeout_s <= 600.0:
            raise WireError("hub: stall_timeout_s must be in [0.05, 600]")
        if not 1 <= self.max_channel <= MAX_CHANNEL:
            raise WireError(f"hub: max_channel must be in 1..{MAX_CHANNEL}")


class _Client:
    """One connection: its outgoing queue, identity and authentication state."""

    def __init__(self, writer: asyncio.StreamWriter, peer: Any, trusted: bool) -> None:
        self.writer = writer
        self.peer = peer
        self.name = "loopback" if trusted else "?"
        self.authenticated = trusted
        self.pending: list[str] = []  # SUBSCRIBEs received before the token
        self.queue: deque[tuple[bytes, bytes]] = deque()
        self.queued = 0  # bytes in `queue`
        self.wake = asyncio.Event()
        self.dropped = 0
        self.dropped_logged = 0
        self.last_drop_log = -1e9
        self.closed = False

    def label(self) -> str:
        host = self.peer[0] if isinstance(self.peer, tuple) and self.peer else self.peer
        port = self.peer[1] if isinstance(self.peer, tuple) and len(self.peer) > 1 else "?"
        return f"{host}:{port} ({self.name})"

    def abort(self) -> None:
        if not self.closed:
            self.closed = True
            self.writer.transport.abort()


class Hub:
    """The relay. `counters` (see `stats()`): messages, bytes (accepted publishes), delivered,
    dropped, slow_disconnects, rejected (protocol violations and oversize), patterns_rejected,
    refused (address not allowed / too many clients), auth_ok, auth_failures, auth_timeouts."""

    def __init__(self, limits: HubLimits | None = None, policy: AccessPolicy | None = None) -> None:
        self.limits = limits or HubLimits()
        self.policy = policy or AccessPolicy()
        self.clients: set[_Client] = set()
        self.routes: Routes[_Client] = Routes()
        self.counters: Counter[str] = Counter()
        self._warn_window, self._warn_count, self._warn_skipped = -1e9, 0, 0

    def _warn(self, msg: str, *args: Any) -> None:
        """A warning about one client, at most `_WARN_PER_S` a second: a peer reconnecting in a
        loop must not flood the log (what was left out is counted in `log_suppressed`)."""
        now = time.monotonic()
        if now - self._warn_window >= 1.0:
            if self._warn_skipped:
                log.warning("hub: %d more client warnings suppressed", self._warn_skipped)
            self._warn_window, self._warn_count, self._warn_skipped = now, 0, 0
        if self._warn_count < _WARN_PER_S:
            self._warn_count += 1
            log.warning(msg, *args)
        else:
            self._warn_skipped += 1
            self.counters["log_suppressed"] += 1

    def stats(self) -> dict[str, int]:
        out = {k: int(self.counters[k]) for k in STAT_KEYS}
        out["clients"] = len(self.clients)
        return out

    # --- relaying ------------------------------------------------------------------------------
    def _relay(self, channel: bytes, data: bytes) -> None:
        """Queue one message for every matching subscriber; never waits."""
        name = channel.decode("utf-8", "replace")
        self.counters["messages"] += 1
        self.counters["bytes"] += len(data)
        if name.startswith(AUTH_PREFIX):
            self.counters["rejected"] += 1  # reserved: nothing is ever relayed there
            return
        targets = self.routes.route(name)
        if not targets:
            return
        header = struct.pack(">ii", PUBLISH, len(channel)) + channel + struct.pack(">i", len(data))
        size = len(header) + len(data)
        lim = self.limits
        for c in targets:
            if c.closed:
                continue
            transport = c.writer.transport
            in_socket = transport.get_write_buffer_size()
            if not c.queue and in_socket < _HIGH_WATER:
                transport.write(header)  # fast path: the socket keeps up, nothing waits
                transport.write(data)
            else:
                buffered = c.queued + in_socket
                if len(c.queue) >= lim.max_queue_messages or buffered + size > lim.max_queue_bytes:
                    self._drop(c, buffered)
                    continue
                c.queue.append((header, data))  # the client's writer task sends it in order
                c.queued += size
                c.wake.set()
            self.counters["delivered"] += 1

    def _drop(self, c: _Client, buffered: int) -> None:
        c.dropped += 1
        self.counters["dropped"] += 1
        now = time.monotonic()
        if now - c.last_drop_log >= _DROP_LOG_EVERY_S:
            c.last_drop_log = now
            log.warning(
                "hub: subscriber %s too slow: %d messages dropped so far (queue %d messages, "
                "%d bytes)",
                c.label(),
                c.dropped,
                len(c.queue),
                buffered,
            )

    async def _write_loop(self, c: _Client) -> None:
        w = c.writer
        try:
            while not c.closed:
                await c.wake.wait()
                c.wake.clear()
                while c.queue and not c.closed:
                    sent = 0
                    while c.queue and sent < _WRITE_CHUNK:
                        header, data = c.queue.popleft()
                        w.write(header)
                        w.write(data)
                        n = len(header) + len(data)
                        c.queued -= n
                        sent += n
                    try:
                        await asyncio.wait_for(w.drain(), self.limits.stall_timeout_s)
                    except TimeoutError:
                        self.counters["slow_disconnects"] += 1
                        log.warning(
                            "hub: disconnecting %s: it took nothing for %.1f s (%d dropped)",
                            c.label(),
                            self.limits.stall_timeout_s,
                            c.dropped,
                        )
                        c.abort()
                        return
        except (ConnectionError, RuntimeError):
            c.abort()

    # --- subscriptions and authentication -----------------------------------------------------
    def _subscribe(self, c: _Client, text: str) -> None:
        if self.routes.count(c) >= self.limits.max_subscriptions:
            self.counters["patterns_rejected"] += 1
            self._warn(
                "hub: %s: more than %d subscriptions; ignoring %r",
                c.label(),
                self.limits.max_subscriptions,
                text[:80],
            )
            return
        try:
            self.routes.subscribe(c, Pattern(text))
        except PatternError as exc:
            self.counters["patterns_rejected"] += 1
            self._warn("hub: %s: subscription %r refused: %s", c.label(), text[:80], exc)

    def _authenticate(self, c: _Client, token: str) -> bool:
        """False when the client must be closed (a wrong token off loopback)."""
        name = self.policy.authenticate(token)
        if c.authenticated:  # loopback: trusted anyway; a token only names it
            if name is not None:
                c.name = name
            return True
        if name is None:
            self.counters["auth_failures"] += 1
            self._warn("hub: closing %s: wrong token", c.label())
            return False
        c.authenticated, c.name = True, name
        self.counters["auth_ok"] += 1
        log.info("hub: %s authenticated", c.label())
        for text in c.pending:
            self._subscribe(c, text)
        c.pending.clear()
        return True

    def _auth_timeout(self, c: _Client) -> None:
        if not c.authenticated and not c.closed:
            self.counters["auth_timeouts"] += 1
            self._warn(
                "hub: closing %s: no token within %.1f s", c.label(), self.policy.auth_timeout_s
            )
            c.abort()

    # --- one connection ------------------------------------------------------------------------
    async def serve_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        peer = writer.get_extra_info("peername")
        kind = self.policy.classify(peer)
        if kind == "refused" or len(self.clients) >= self.limits.max_clients:
            self.counters["refused"] += 1
            why = "address not allowed" if kind == "refused" else "too many clients"
            self._warn("hub: refusing %s: %s", peer, why)
            writer.transport.abort()
            return
        c = _Client(writer, peer, trusted=kind == "trusted")
        self.clients.add(c)
        writer.transport.set_write_buffer_limits(high=_HIGH_WATER)
        sender = asyncio.create_task(self._write_loop(c))
        timer = None
        if not c.authenticated:
            loop = asyncio.get_running_loop()
            timer = loop.call_later(self.policy.auth_timeout_s, self._auth_timeout, c)
        try:
            writer.write(struct.pack(">ii", MAGIC_SERVER, VERSION))
            magic, _version = struct.unpack(">ii", await reader.readexactly(8))
            if magic != MAGIC_CLIENT:
                raise ValueError(f"bad client magic 0x{magic & 0xFFFFFFFF:08x}")
            await self._read_loop(c, reader)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass  # the client went away (or was closed by the hub)
        except ValueError as exc:
            self.counters["rejected"] += 1
            self._warn("hub: closing %s: %s", c.label(), exc)
        finally:
            if timer is not None:
                timer.cancel()
            self.clients.discard(c)
            self.routes.remove(c)
            c.abort()
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await sender

    async def _read_loop(self, c: _Client, reader: asyncio.StreamReader) -> None:
        lim = self.limits
        while not c.closed:
            kind, n = struct.unpack(">ii", await reader.readexactly(8))
            if not 0 <= n <= lim.max_channel:
                raise ValueError(f"channel length {n} out of range (max {lim.max_channel})")
            raw = await reader.readexactly(n)
            if kind == PUBLISH:
                (size,) = struct.unpack(">i", await reader.readexactly(4))
                if not 0 <= size <= lim.max_message:
                    raise ValueError(f"message size {size} out of range (max {lim.max_message})")
                data = await reader.readexactly(size)
                if not c.authenticated:
                    self.counters["auth_failures"] += 1
                    self._warn("hub: closing %s: published before presenting a token", c.label())
                    return
                self._relay(raw, data)
                continue
            text = raw.decode("utf-8", "replace")
            if kind == SUBSCRIBE:
                if text.startswith(AUTH_PREFIX):
                    if not self._authenticate(c, text[len(AUTH_PREFIX) :]):
                        return
                elif not c.authenticated:
                    if len(c.pending) >= lim.max_subscriptions:
                        raise ValueError("too many subscriptions before authenticating")
                    c.pending.append(text)
                else:
                    self._subscribe(c, text)
            elif kind == UNSUBSCRIBE:
                if text in c.pending:
                    c.pending.remove(text)
                self.routes.unsubscribe(c, text)
            else:
                raise ValueError(f"unknown message type {kind}")


async def serve(
    host: str | list[str],
    port: int,
    ready: asyncio.Event | None = None,
    hub: Hub | None = None,
) -> None:
    """Run the hub until cancelled; logs its counters when it ends."""
    hub = hub or Hub()
    server = await asyncio.start_server(hub.serve_client, host, port)
    try:
        async with server:
            if ready is not None:
                ready.set()
            names = [sock.getsockname() for sock in server.sockets]
            where = ", ".join(f"{name[0]}:{name[1]}" for name in names)
            log.info("LCM TCP hub listening on %s", where)
            await server.serve_forever()
    finally:
        log.info("hub stats %s", json.dumps(hub.stats(), sort_keys=True))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="LCM tcpq:// hub (loopback by default)")
    p.add_argument(
        "--host", action="append", help="address to bind (repeatable; default 127.0.0.1)"
    )
    p.add_argument("--port", type=int, default=7700)
    p.add_argument(
        "--allow",
        action="append",
        default=[],
        help="network or address allowed off loopback (repeatable), e.g. 192.168.1.0/24",
    )
    p.add_argument("--tokens", help="client tokens file ('name token' lines, mode 600)")
    p.add_argument("--auth-timeout", type=float, default=2.0, help="s to present a token")
    p.add_argument("--max-queue-mb", type=float, default=16.0, help="per-client queue (MiB)")
    p.add_argument("--max-queue-messages", type=int, default=10_000)
    p.add_argument("--max-message-mb", type=float, default=MAX_DATA / 2**20)
    p.add_argument("--stall-timeout", type=float, default=5.0, help="s before a stuck client goes")
    p.add_argument(
        "--max-clients",
        type=int,
        default=HubLimits.max_clients,
        help="connections at once (a fleet: one per robot, plus the edge and monitors)",
    )
    p.add_argument("--new-token", action="store_true", help="print a fresh token and exit")
    return p


def build(args: argparse.Namespace) -> tuple[list[str], Hub]:
    """Hosts and a configured hub from the command line; raises WireError on a bad config."""
    hosts = args.host or ["127.0.0.1"]
    policy = AccessPolicy(
        allow=parse_networks(args.allow),
        tokens=load_tokens(args.tokens),
        auth_timeout_s=args.auth_timeout,
    )
    exposed = [h for h in hosts if not is_loopback_host(h)]
    if exposed and not policy.allow:
        raise AuthConfigError(
            f"binding {', '.join(exposed)} needs --allow NETWORK and client tokens "
            "(docs/security.md); only loopback clients could connect otherwise"
        )
    limits = HubLimits(
        max_queue_bytes=int(args.max_queue_mb * 2**20),
        max_queue_messages=args.max_queue_messages,
        max_message=int(args.max_message_mb * 2**20),
        stall_timeout_s=args.stall_timeout,
        max_clients=args.max_clients,
    )
    return hosts, Hub(limits, policy)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.new_token:
        print(new_token())
        return 0
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        hosts, hub = build(args)
    except WireError as exc:
        log.error("hub: bad configuration: %s", exc)
        return 2

    async def run() -> None:
        task = asyncio.ensure_future(serve(hosts, args.port, hub=hub))
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        loop.add_signal_handler(
            signal.SIGUSR1, lambda: log.info("hub stats %s", json.dumps(hub.stats()))
        )
        with contextlib.suppress(asyncio.CancelledError):
            await task

    asyncio.run(run())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
