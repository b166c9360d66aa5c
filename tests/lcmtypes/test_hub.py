"""The hub's clients cannot stall it: slow subscribers, evil patterns, oversize claims.

Real sockets on loopback, LCM's own tcpq client for publishers and live subscribers, a raw socket
for the clients LCM's library would not be (one that stops reading, one with a hostile pattern).
Timings are in bench/hub.py; the bounds here are liveness bounds (seconds), not performance.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import lcm
import pytest

from lcmtypes import channels
from lcmtypes import robocloud as rc
from lcmtypes.hub import Hub, HubLimits
from lcmtypes.hub_match import Pattern, PatternError, Routes
from tests.lcmtypes.hubthread import HubThread, RawClient

VIEW_BYTES = 100_000  # an RC_VIEW of a large object
N_VIEWS = 300  # 30 MB


class Listener:
    """An LCM tcpq client in its own thread, recording (channel, arrival time, payload size)."""

    def __init__(self, url: str, patterns: list[str]) -> None:
        self.lc = lcm.LCM(url)
        self.got: list[tuple[str, float, int]] = []
        for p in patterns:
            self.lc.subscribe(p, self._on)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on(self, channel: str, data: bytes) -> None:
        self.got.append((channel, time.monotonic(), len(data)))

    def _run(self) -> None:
        while not self._stop.is_set():
            self.lc.handle_timeout(50)

    def count(self, channel: str) -> int:
        return sum(1 for c, _, _ in self.got if c == channel)

    def wait(self, channel: str, n: int, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.count(channel) >= n:
                return True
            time.sleep(0.01)
        return False

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


@pytest.fixture
def hub() -> Iterator[HubThread]:
    h = HubThread(Hub(HubLimits(max_queue_bytes=8 << 20, stall_timeout_s=1.0)))
    yield h
    h.stop()


def _view(seq: int) -> bytes:
    v = rc.view_t()
    v.header.robot_id = "pub"
    v.header.seq = seq
    v.request_id = "load"
    v.cloud = bytes(VIEW_BYTES)
    v.cloud_size = VIEW_BYTES
    return bytes(v.encode())


def test_a_stalled_subscriber_does_not_stall_the_publisher(hub: HubThread) -> None:
    stalled = RawClient(hub.port, rcvbuf=4096)
    stalled.subscribe(".*")  # a paused lcm-spy / a robot whose Wi-Fi died, TCP still open
    live = Listener(hub.url, [channels.RC_VIEW, "PING"])
    publisher = lcm.LCM(hub.url)
    time.sleep(0.3)  # both subscriptions reached the hub
    done = threading.Event()

    def push() -> None:
        for i in range(N_VIEWS):
            publisher.publish(channels.RC_VIEW, _view(i))
        done.set()

    pusher = threading.Thread(target=push, daemon=True)
    try:
        pusher.start()
        assert done.wait(30), "the publisher was stalled by a subscriber that stopped reading"
        assert live.wait(channels.RC_VIEW, N_VIEWS, 30)
        assert live.count(channels.RC_VIEW) == N_VIEWS
        sent = time.monotonic()
        publisher.publish("PING", b"x")
        assert live.wait("PING", 1, 5)  # liveness, not a latency figure (bench/hub.py has those)
        assert next(t for c, t, _ in live.got if c == "PING") >= sent
        stats = hub.stats()
        assert stats["dropped"] > 0  # the stalled subscriber's overflow, counted
        for _ in range(50):  # and it is disconnected once its socket took nothing for 1 s
            if hub.stats()["slow_disconnects"] == 1:
                break
            time.sleep(0.1)
        assert hub.stats()["slow_disconnects"] == 1
        assert hub.stats()["clients"] == 2  # the live client and the publisher stay
    finally:
        live.stop()
        stalled.close()
        pusher.join(30)


def test_an_evil_pattern_costs_nothing_and_bad_patterns_are_refused(hub: HubThread) -> None:
    evil = RawClient(hub.port)
    evil.subscribe("(a+)+b")  # froze the old hub 5.5-6.9 s on a 27-character channel
    evil.subscribe(r"(x)\1")  # a back-reference: not RE2, refused, counted
    live = Listener(hub.url, ["PING", "a+"])
    publisher = lcm.LCM(hub.url)
    time.sleep(0.3)
    try:
        start = time.monotonic()
        publisher.publish("a" * 27, b"evil")
        publisher.publish("PING", b"x")
        assert live.wait("PING", 1, 5)
        assert time.monotonic() - start < 2.0  # the old hub needed > 5 s here
        assert live.count("a" * 27) == 1
        stats = hub.stats()
        assert stats["patterns_rejected"] == 1
        assert stats["clients"] == 3  # a refused pattern does not close its client
    finally:
        live.stop()
        evil.close()


def test_oversize_channel_and_message_claims_close_only_that_client(hub: HubThread) -> None:
    live = Listener(hub.url, ["PING"])
    big = RawClient(hub.port)
    big.sock.sendall((1).to_bytes(4, "big") + (300).to_bytes(4, "big"))  # channel of 300 bytes
    huge = RawClient(hub.port)
    huge.sock.sendall(
        (1).to_bytes(4, "big") + (4).to_bytes(4, "big") + b"PING" + (64 << 20).to_bytes(4, "big")
    )
    time.sleep(0.3)
    try:
        lcm.LCM(hub.url).publish("PING", b"x")
        assert live.wait("PING", 1, 5)
        assert hub.stats()["rejected"] == 2
    finally:
        live.stop()
        big.close()
        huge.close()


def test_routes_cache_and_caps() -> None:
    routes: Routes[str] = Routes(max_channels=2)
    routes.subscribe("spy", Pattern(".*"))
    routes.subscribe("robot", Pattern(r"RC_RESULT\.r1"))
    assert routes.route("RC_RESULT.r1") == ("spy", "robot")
    assert routes.route("RC_RESULT.r2") == ("spy",)
    assert routes.route("RC_RESULT.r1") == ("spy", "robot")
    assert (routes.lookups, routes.misses) == (3, 2)  # the third lookup came from the cache
    routes.route("X")  # a third name: the cache is bounded, so it starts over
    routes.subscribe("robot", Pattern(r"RC_RESULT\.r1"))  # twice (two handlers in one client)
    routes.unsubscribe("robot", r"RC_RESULT\.r1")
    assert routes.route("RC_RESULT.r1") == ("spy", "robot")  # one subscription is left
    assert routes.count("robot") == 1
    routes.unsubscribe("robot", r"RC_RESULT\.r1")
    assert routes.route("RC_RESULT.r1") == ("spy",)
    with pytest.raises(PatternError, match="RE2"):
        Pattern("(?=look)ahead")
    with pytest.raises(PatternError, match="longer"):
        Pattern("a" * 300)
    assert Pattern("CHAN_.*").matches("CHAN_7") and not Pattern("CHAN_.*").matches("xCHAN_7")


def test_per_robot_channel_names() -> None:
    assert channels.for_robot(channels.RC_RESULT, "robot-1") == "RC_RESULT.robot-1"
    # an id that cannot be part of a channel name keeps the shared channel, on both ends alike
    assert channels.for_robot(channels.RC_RESULT, "r 1") == channels.RC_RESULT
    assert channels.for_robot(channels.RC_VIEW_ACK, "x" * 60) == channels.RC_VIEW_ACK
    mine = Pattern(channels.exact(channels.for_robot(channels.RC_RESULT, "r-1")))
    assert mine.matches("RC_RESULT.r-1") and not mine.matches("RC_RESULTxr-1")
    monitor = Pattern(channels.any_robot(channels.RC_RESULT))
    assert monitor.matches("RC_RESULT") and monitor.matches("RC_RESULT.r-1")
    assert not monitor.matches("RC_RESULTS")
    # LCM's own (GRegex) matcher reads the patterns the same way as the hub's RE2
    lc = lcm.LCM("memq://")
    got: list[str] = []
    lc.subscribe(
        channels.exact(channels.for_robot("RC_RESULT", "r-1_a")), lambda c, _d: got.append(c)
    )
    lc.subscribe(channels.any_robot("RC_VIEW_ACK"), lambda c, _d: got.append(c))
    for ch in (
        "RC_RESULT.r-1_a",
        "RC_RESULTxr-1_a",
        "RC_VIEW_ACK",
        "RC_VIEW_ACK.z",
        "RC_VIEW_ACKS",
    ):
        lc.publish(ch, b"x")
    while lc.handle_timeout(10) > 0:
        pass
    assert got == ["RC_RESULT.r-1_a", "RC_VIEW_ACK", "RC_VIEW_ACK.z"]


def test_a_fleet_fits_the_default_client_limit_and_the_flag_raises_it() -> None:
    """One connection per robot: 300 robots (bench/fleet.py) plus the edge and monitors fit the
    default, and --max-clients sets the limit (256 used to refuse robot 256 onwards)."""
    from lcmtypes.hub import _parser, build

    assert HubLimits().max_clients >= 300 + 8
    _hosts, hub = build(_parser().parse_args(["--max-clients", "2048"]))
    assert hub.limits.max_clients == 2048
