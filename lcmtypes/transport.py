"""Opening LCM from a configured URL, and a typed bus on top of it.

Three transports, all LCM's own providers:
- ``tcpq://127.0.0.1:7700`` (one machine, robot on Wi-Fi): through a TCP hub; lossless.
  `ensure_hub` starts the project's loopback hub (`lcmtypes.hub`) when nothing listens there.
- ``udpm://239.255.76.67:7667?ttl=1`` (wired robot LAN): multicast. LCM's defaults drop bursts of
  100 KB messages silently (kernel buffer ~208 KB, subscription queue of 30), so `open_lcm` always
  adds ``recv_buf_size`` and `Bus` raises every subscription's queue capacity.
- ``memq://`` (unit tests, one process).
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar
from urllib.parse import parse_qsl, urlencode, urlsplit

import lcm

from lcmtypes import versions
from lcmtypes.errors import MessageError, TransportError

log = logging.getLogger("lcmtypes.transport")

DEFAULT_RECV_BUF = 8 * 1024 * 1024  # bytes; the kernel caps it at net.core.rmem_max
DEFAULT_QUEUE_CAPACITY = 1000  # messages per subscription (LCM's default is 30)
SCHEMES = ("udpm", "tcpq", "memq", "file")


class LcmMessage(Protocol):
    def encode(self) -> bytes: ...


M = TypeVar("M")


@dataclass(frozen=True)
class LcmUrl:
    scheme: str
    host: str
    port: int | None
    params: tuple[tuple[str, str], ...]
    raw: str

    def with_defaults(self) -> str:
        """The URL LCM is opened with: udpm gets a receive buffer unless one is given."""
        if self.scheme != "udpm":
            return self.raw
        params = dict(self.params)
        params.setdefault("recv_buf_size", str(DEFAULT_RECV_BUF))
        return f"udpm://{self.host}:{self.port}?{urlencode(params)}"


def parse_url(url: str) -> LcmUrl:
    """Parse and check an LCM URL; raises TransportError naming what is wrong."""
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES:
        raise TransportError(f"LCM URL {url!r}: scheme must be one of {', '.join(SCHEMES)}")
    try:
        port = parts.port
    except ValueError as exc:
        raise TransportError(f"LCM URL {url!r}: bad port") from exc
    if parts.scheme in ("udpm", "tcpq") and (not parts.hostname or port is None):
        raise TransportError(f"LCM URL {url!r}: needs host:port")
    return LcmUrl(parts.scheme, parts.hostname or "", port, tuple(parse_qsl(parts.query)), url)


def open_lcm(url: str) -> lcm.LCM:
    """Open LCM for `url` (with the receive-buffer default for udpm)."""
    parsed = parse_url(url)
    try:
        return lcm.LCM(parsed.with_defaults())
    except (RuntimeError, OSError) as exc:
        raise TransportError(f"cannot open LCM at {url!r}: {exc}") from exc


def no_delay(lc: lcm.LCM) -> int:
    """tcpq: set TCP_NODELAY on LCM's socket to the hub; returns the descriptor tuned (-1: none).

    LCM's tcpq client writes a message as several small send()s and leaves Nagle's algorithm
    on, so a message's tail waits for the hub's delayed ACK: measured on loopback, a ping through
    the hub (one message each way) took p50 44 ms / p99 70 ms, and 0.07 / 0.24-0.39 ms with
    TCP_NODELAY (bench/fleet.py, docs/scale.md). LCM opens a new socket when it reconnects, so
    `Bus` re-applies this whenever the descriptor changes."""
    fd = int(lc.fileno())
    if fd < 0:
        return -1
    try:
        sock = socket.fromfd(fd, socket.AF_INET, socket.SOCK_STREAM)  # a dup: closed below
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        finally:
            sock.close()
    except OSError as exc:  # not a TCP socket, or gone: nothing to tune
        log.debug("TCP_NODELAY not set on descriptor %d: %s", fd, exc)
        return -1
    return fd


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


class HubProcess:
    """A TCP hub started by `ensure_hub`; `stop()` ends it."""

    def __init__(self, proc: subprocess.Popen[bytes], host: str, port: int) -> None:
        self.proc, self.host, self.port = proc, host, port

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def ensure_hub(url: str, timeout_s: float = 10.0) -> HubProcess | None:
    """For a tcpq:// URL on this machine, start the hub unless one already listens.

    Returns the started hub (the caller stops it) or None when nothing had to be started.
    """
    parsed = parse_url(url)
    if parsed.scheme != "tcpq":
        return None
    assert parsed.port is not None
    if _listening(parsed.host, parsed.port):
        return None
    if parsed.host not in ("127.0.0.1", "localhost"):
        raise TransportError(f"no LCM hub at {parsed.host}:{parsed.port}; start it on that host")
    cmd = [sys.executable, "-m", "lcmtypes.hub", "--host", "127.0.0.1", "--port", str(parsed.port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise TransportError(
                f"LCM hub exited with {proc.returncode} (port {parsed.port} busy?)"
            )
        if _listening("127.0.0.1", parsed.port):
            return HubProcess(proc, "127.0.0.1", parsed.port)
        time.sleep(0.05)
    proc.kill()
    raise TransportError(f"LCM hub did not start on port {parsed.port} within {timeout_s} s")


class Bus:
    """Typed publish / subscribe over one LCM instance.

    Handlers receive decoded messages. A message that does not decode as the channel's type
    (truncated, foreign type, garbage) is logged with its channel and counted in
    `rejected[channel]`; it never reaches the handler and never raises into the handle loop.
    An exception raised by a handler is logged and counted in `handler_errors[channel]`.
    A message of another protocol revision (lcmtypes.versions) is refused the same way and also
    counted in `refused[channel]`, with one log line per peer and revision naming both revisions;
    `publish` stamps this build's revision into every header. role: "edge" or "agent" (wording).
    """

    def __init__(
        self, url: str, queue_capacity: int = DEFAULT_QUEUE_CAPACITY, role: str = "peer"
    ) -> None:
        self.url = url
        self.versions = versions.Refusals(role, log)
        self.refused: Counter[str] = Counter()
        self.lc = open_lcm(url)
        self.queue_capacity = queue_capacity
        self.received: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.handler_errors: Counter[str] = Counter()
        self.published: Counter[str] = Counter()
        self._subs: list[Any] = []
        self._tcp = parse_url(url).scheme == "tcpq"
        self._tuned = no_delay(self.lc) if self._tcp else -1

    def _retune(self) -> None:
        """After LCM reconnected (a new socket): TCP_NODELAY on it too."""
        if self._tcp and int(self.lc.fileno()) != self._tuned:
            self._tuned = no_delay(self.lc)

    def publish(self, channel: str, msg: LcmMessage) -> None:
        versions.stamp(msg)
        try:
            self.lc.publish(channel, msg.encode())
        finally:
            self._retune()
        self.published[channel] += 1

    def publish_raw(self, channel: str, data: bytes) -> None:
        try:
            self.lc.publish(channel, data)
        finally:
            self._retune()
        self.published[channel] += 1

    def subscribe(self, channel: str, msg_type: Any, handler: Callable[[Any], None]) -> None:
        """Call `handler(decoded)` for every message on `channel` that decodes as `msg_type`."""

        def on_message(chan: str, data: bytes) -> None:
            try:
                msg = decode(msg_type, data, chan)
            except MessageError as exc:
                self.rejected[chan] += 1
                if self.versions.check_undecodable(chan, data):
                    self.refused[chan] += 1
                else:
                    log.warning("%s", exc)
                return
            if not self.versions.check_decoded(chan, msg):
                self.rejected[chan] += 1
                self.refused[chan] += 1
                return
            self.received[chan] += 1
            try:
                handler(msg)
            except Exception:
                self.handler_errors[chan] += 1
                log.exception("handler for %s failed", chan)

        sub = self.lc.subscribe(channel, on_message)
        sub.set_queue_capacity(self.queue_capacity)
        self._subs.append(sub)

    def fileno(self) -> int:
        self._retune()
        return int(self.lc.fileno())

    def handle(self, timeout_s: float) -> bool:
        """Dispatch at most one message, waiting up to `timeout_s`; True if one was handled."""
        return int(self.lc.handle_timeout(max(0, int(timeout_s * 1000)))) > 0

    def drain(self) -> int:
        """Dispatch every message already waiting; returns how many."""
        n = 0
        while self.handle(0):
            n += 1
        return n

    def close(self) -> None:
        for sub in self._subs:
            self.lc.unsubscribe(sub)
        self._subs.clear()


def decode(msg_type: Any, data: bytes, channel: str = "?") -> Any:
    """Decode `data` as `msg_type`, raising MessageError naming the channel and type."""
    try:
        return msg_type.decode(data)
    except Exception as exc:  # lcm-gen code raises ValueError, struct.error, IndexError, ...
        raise MessageError(
            f"channel {channel}: {len(data)} bytes are not a valid {msg_type.__name__}: {exc}"
        ) from exc
