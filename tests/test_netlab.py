"""The fault lab measures the faults it injects (tests/netlab.py, tests/netrelay.py).

Each fault the campaign (bench/faults.py) uses is checked here by measuring it across the veth:
loss within 5 points of the configured rate (and per IP fragment: a 20 KB datagram is 14 packets),
a partition that passes nothing and heals, a rate cap, and the relays' delay, jitter and
reordering. Needs root, iproute2 and nftables: in CI (root) it must run; elsewhere it skips.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator

import pytest

from tests.netlab import (
    EDGE_IP,
    GROUP,
    INNER_GROUP,
    INNER_PORT,
    ROBOT_IP,
    ROOT,
    NetLab,
    unavailable,
)

pytestmark = pytest.mark.netns
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


@pytest.fixture(scope="module")
def lab() -> Iterator[NetLab]:
    why = unavailable()
    if why is not None:
        if os.environ.get("CI"):
            pytest.fail(f"fault lab cannot run in CI: {why}")
        pytest.skip(why)
    with NetLab() as lab:
        yield lab


@pytest.fixture(autouse=True)
def _clean(lab: NetLab) -> Iterator[None]:
    lab.clear()
    yield
    lab.clear()


def _start(lab: NetLab, side: str, *args: str) -> subprocess.Popen[str]:
    p = subprocess.Popen(lab.python(side, "-m", "tests.netrelay", *args), stdout=subprocess.PIPE,
                         text=True, cwd=ROOT, env=ENV)  # fmt: skip
    assert p.stdout is not None and p.stdout.readline().strip() == "READY"
    return p


def _send(lab: NetLab, side: str, *args: str) -> None:
    subprocess.run(lab.python(side, "-m", "tests.netrelay", "udp-send", *args), check=True,
                   cwd=ROOT, env=ENV, capture_output=True, timeout=60)  # fmt: skip


def _result(p: subprocess.Popen[str]) -> dict[str, float]:
    out, _ = p.communicate(timeout=60)
    return dict(json.loads(out.strip().splitlines()[-1]))


def _udp(
    lab: NetLab, to: str, count: int, size: int, rate_hz: float, first_s: float = 5.0
) -> dict[str, float]:
    src, ip = ("robot", EDGE_IP) if to == "edge" else ("edge", ROBOT_IP)
    rx = _start(lab, to, "udp-recv", f"{ip}:9100", "--idle-s", "0.5", "--first-s", str(first_s))
    _send(lab, src, f"{ip}:9100", "--count", str(count), "--size", str(size),
          "--rate-hz", str(rate_hz))  # fmt: skip
    return _result(rx)


def _links() -> set[str]:
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
    return {line.split(":")[1].strip().split("@")[0] for line in out.splitlines()}


def test_the_lab_touches_no_host_interface_and_goes_away() -> None:
    if unavailable():
        pytest.skip(str(unavailable()))
    before = _links()
    addrs = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
    with NetLab() as lab:
        assert _links() == before  # both veth ends live inside the namespaces
        inside = subprocess.run([*lab.prefix("robot"), "ip", "-o", "link"], capture_output=True,
                                text=True, check=True).stdout  # fmt: skip
        assert lab.robot_dev in inside
        ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert lab.edge_ns in ns and lab.robot_ns in ns
    assert _links() == before
    assert subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout == addrs
    ns = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert lab.edge_ns not in ns and lab.robot_ns not in ns


@pytest.mark.parametrize(("pct", "to"), [(5.0, "edge"), (20.0, "robot")])
def test_loss_is_measured_within_five_points(lab: NetLab, pct: float, to: str) -> None:
    assert _udp(lab, to, 1000, 100, 0)["received"] == 1000  # clean first
    lab.loss(pct)
    got = _udp(lab, to, 2000, 100, 4000)
    measured = 100.0 * (1 - got["received"] / 2000)
    assert abs(measured - pct) <= 5.0, f"configured {pct} %, measured {measured:.1f} %"


def test_loss_is_per_packet_so_a_fragmented_datagram_rarely_survives(lab: NetLab) -> None:
    lab.loss(20.0)
    got = _udp(lab, "edge", 300, 20_000, 300)  # 20 000 B on a 1500 B MTU: 14 IP fragments
    share = got["received"] / 300
    assert abs(share - 0.8**14) <= 0.05, f"{share:.3f} of 20 KB datagrams arrived"


def test_a_partition_passes_nothing_and_heals(lab: NetLab) -> None:
    lab.partition()
    assert _udp(lab, "edge", 200, 100, 2000, first_s=1.5)["received"] == 0
    assert _udp(lab, "robot", 200, 100, 2000, first_s=1.5)["received"] == 0
    lab.heal()
    assert _udp(lab, "edge", 200, 100, 2000)["received"] == 200


def test_the_rate_cap_is_measured(lab: NetLab) -> None:
    lab.rate(1.0)
    sink = _start(lab, "edge", "tcp-sink", f"{EDGE_IP}:9101")
    code = (f"import socket; s = socket.create_connection(('{EDGE_IP}', 9101)); "
            "s.sendall(b'x' * 200_000); s.close()")  # fmt: skip
    subprocess.run(lab.python("robot", "-c", code), check=True, timeout=60)
    got = _result(sink)
    mbit = got["bytes"] * 8 / got["seconds"] / 1e6
    assert got["bytes"] == 200_000
    assert 0.7 <= mbit <= 1.1, f"{mbit:.2f} Mbit/s through a 1 Mbit/s cap"


def test_the_tcp_relay_delays_each_direction(lab: NetLab) -> None:
    echo = _start(lab, "edge", "tcp-echo", f"{EDGE_IP}:9102")
    relay = _start(lab, "robot", "tcp", "--listen", "127.0.0.1:9103", "--to", f"{EDGE_IP}:9102",
                   "--delay-ms", "100", "--jitter-ms", "20")  # fmt: skip
    code = (
        "import socket, time, json\n"
        "s = socket.create_connection(('127.0.0.1', 9103)); rtts = []\n"
        "for i in range(10):\n"
        "    t = time.monotonic(); s.sendall(b'ping'); n = 0\n"
        "    while n < 4: n += len(s.recv(16))\n"
        "    rtts.append(time.monotonic() - t)\n"
        "print(json.dumps(rtts))\n"
    )
    try:
        out = subprocess.run(lab.python("robot", "-c", code), capture_output=True, text=True,
                             check=True, timeout=60).stdout  # fmt: skip
    finally:
        relay.kill()
        echo.kill()
        relay.wait()
        echo.wait()
    rtts = json.loads(out)
    assert min(rtts) >= 2 * 0.080  # each direction at least delay - jitter
    assert sum(rtts) / len(rtts) >= 2 * 0.100 * 0.9, rtts


def test_the_udpm_relay_delays_and_reorders_multicast(lab: NetLab) -> None:
    relay = _start(lab, "robot", "udpm", "--outer-if", ROBOT_IP, "--delay-ms", "100",
                   "--reorder", "0.2", "--reorder-ms", "40")  # fmt: skip
    try:
        # robot -> edge: the robot sends on its loopback group (ttl 0), the relay onto the veth
        rx = _start(lab, "edge", "udp-recv", f"{GROUP}:7667", "--group", GROUP,
                    "--iface", EDGE_IP)  # fmt: skip
        _send(lab, "robot", f"{INNER_GROUP}:{INNER_PORT}", "--count", "300", "--rate-hz", "200",
              "--ttl", "0")  # fmt: skip
        up = _result(rx)
        # edge -> robot: multicast with ttl=1 on the veth, relayed to the robot's loopback group
        rx = _start(lab, "robot", "udp-recv", f"{INNER_GROUP}:{INNER_PORT}", "--group",
                    INNER_GROUP, "--iface", "127.0.0.1")  # fmt: skip
        _send(lab, "edge", f"{GROUP}:7667", "--count", "300", "--rate-hz", "200", "--ttl", "1")
        down = _result(rx)
    finally:
        relay.kill()
        relay.wait()
    for got in (up, down):
        assert got["received"] == got["unique"] == 300  # nothing lost or doubled by the relay
        assert got["delay_min_s"] >= 0.100
        # held back 40 ms at 5 ms spacing: about a fifth of the datagrams are overtaken
        assert 0.08 <= got["out_of_order"] / 300 <= 0.32, got


def test_loss_spares_a_namespaces_own_multicast_looped_back(lab: NetLab) -> None:
    # the edge's own results, looped back to a local watcher, pass the veth's ingress hook too
    lab.loss(20.0)
    rx = _start(lab, "edge", "udp-recv", f"{GROUP}:7667", "--group", GROUP, "--iface", EDGE_IP,
                "--idle-s", "0.5")  # fmt: skip
    _send(lab, "edge", f"{GROUP}:7667", "--count", "500", "--rate-hz", "2000", "--ttl", "1")
    assert _result(rx)["received"] == 500
