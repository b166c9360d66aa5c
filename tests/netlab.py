"""A two-host network lab: robot and edge in two network namespaces joined by one veth pair.

Everything lives inside the two namespaces (addresses, routes, filters, queues) and goes when the
lab is closed (`ip netns del` removes the veth too); nothing is put on the host's interfaces.
Multicast is routed on the veth only, so `udpm://...?ttl=1` reaches the other namespace and no
further (docs/reliability.md, docs/wire.md).

Faults this kernel can inject without netem (no sch_netem, no NFQUEUE here):
- loss: an nftables `netdev` ingress filter on each veth end drops `numgen random` packets coming
  from the other end, i.e. per IP packet (per fragment of a large datagram), in both directions
  (only the peer's: a namespace's own multicast, looped back to its local sockets, also passes
  the veth's ingress hook and must not be dropped);
- partition: the same filter dropping everything;
- rate: a `tc tbf` queue on each veth end's egress;
- delay, jitter, reordering: a userspace relay in the robot namespace between the robot's
  processes and the veth (`tests.netrelay`: a TCP relay for tcpq, a multicast relay for udpm).

Needs root, iproute2 (`ip`, `tc`) and nftables (`nft`): `unavailable()` says what is missing.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path
from types import TracebackType

ROOT = Path(__file__).resolve().parents[1]
EDGE_IP = "10.78.0.1"
ROBOT_IP = "10.78.0.2"
GROUP = "239.255.76.67"  # the project's udpm group, on the veth
INNER_GROUP = "239.255.76.68"  # the robot's side of the udpm relay, on the robot's loopback
UDPM_PORT = 7667
INNER_PORT = 7668  # another port: a socket on *:7667 would also get the veth group's datagrams


def unavailable() -> str | None:
    """Why the lab cannot be built here (None when it can)."""
    if os.geteuid() != 0:
        return "needs root for `ip netns add`"
    for tool, pkg in (("ip", "iproute2"), ("tc", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            return f"needs `{tool}` (Debian package {pkg})"
    return None


def _run(*args: str) -> str:
    done = subprocess.run(list(args), capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)}: {done.stderr.strip()}")
    return done.stdout


class NetLab:
    """`with NetLab() as lab:` two namespaces, `lab.edge_ns` and `lab.robot_ns`, joined by a veth
    pair (edge 10.78.0.1/24, robot 10.78.0.2/24); faults set and cleared with the methods."""

    def __init__(self, tag: str | None = None) -> None:
        self.tag = tag or uuid.uuid4().hex[:6]
        self.edge_ns, self.robot_ns = f"rc-fe-{self.tag}", f"rc-fr-{self.tag}"
        self.edge_dev, self.robot_dev = f"rfe{self.tag}", f"rfr{self.tag}"
        self.faults: dict[str, float] = {}

    # --- life cycle -----------------------------------------------------------------------------
    def up(self) -> NetLab:
        _run("ip", "netns", "add", self.edge_ns)
        try:
            _run("ip", "netns", "add", self.robot_ns)
            e, r = self.edge_ns, self.robot_ns
            _run("ip", "-n", e, "link", "add", self.edge_dev, "type", "veth", "peer", "name",
                 self.robot_dev)  # fmt: skip
            _run("ip", "-n", e, "link", "set", self.robot_dev, "netns", r)
            for ns, dev, ip in ((e, self.edge_dev, EDGE_IP), (r, self.robot_dev, ROBOT_IP)):
                _run("ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
                _run("ip", "-n", ns, "link", "set", dev, "up", "multicast", "on")
                _run("ip", "-n", ns, "link", "set", "lo", "up", "multicast", "on")
                _run("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # ttl=1: one hop
            # the udpm relay's robot-side group stays on the robot's loopback
            _run("ip", "-n", r, "route", "add", f"{INNER_GROUP}/32", "dev", "lo")
            for ns, dev in ((e, self.edge_dev), (r, self.robot_dev)):
                self.nft(ns, "add table netdev rcfault")
                self.nft(ns, f"add chain netdev rcfault in {{ type filter hook ingress device "
                             f'"{dev}" priority 0; }}')  # fmt: skip
        except BaseException:
            self.down()
            raise
        return self

    def down(self) -> None:
        """Remove both namespaces, first ending what still runs in them (e.g. the recognition
        workers of an edge daemon killed with -9: orphans that would keep the namespace alive)."""
        for ns in (self.robot_ns, self.edge_ns):
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
            for pid in pids.stdout.split():
                with contextlib.suppress(OSError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)

    def __enter__(self) -> NetLab:
        return self.up()

    def __exit__(
        self, t: type[BaseException] | None, v: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.down()

    # --- running things inside ------------------------------------------------------------------
    def prefix(self, side: str) -> list[str]:
        """argv prefix running a command in the `edge` or `robot` namespace."""
        return ["ip", "netns", "exec", self.edge_ns if side == "edge" else self.robot_ns]

    def python(self, side: str, *args: str) -> list[str]:
        return [*self.prefix(side), sys.executable, *args]

    @staticmethod
    def nft(ns: str, rule: str) -> None:
        _run("ip", "netns", "exec", ns, "nft", rule)

    # --- faults ---------------------------------------------------------------------------------
    def _ends(self) -> tuple[tuple[str, str, str], tuple[str, str, str]]:
        """(namespace, its veth end, the other end's address) for both ends."""
        return (self.edge_ns, self.edge_dev, ROBOT_IP), (self.robot_ns, self.robot_dev, EDGE_IP)

    def clear(self) -> None:
        """No loss, no partition, no rate cap."""
        for ns, dev, _peer in self._ends():
            self.nft(ns, "flush chain netdev rcfault in")
            subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "del", "dev", dev, "root"],
                           capture_output=True, check=False)  # fmt: skip
        self.faults = {}

    def loss(self, pct: float) -> None:
        """Drop `pct` % of the IP packets arriving at each end (both directions, independently)."""
        if not 0.0 <= pct <= 100.0:
            raise ValueError(f"loss {pct} % is not a percentage")
        for ns, _dev, peer in self._ends():
            self.nft(ns, "flush chain netdev rcfault in")
            if pct > 0:
                n = round(pct * 100)
                self.nft(ns, f"add rule netdev rcfault in ip saddr {peer} "
                             f"numgen random mod 10000 < {n} drop")  # fmt: skip
        self.faults["loss_pct"] = pct

    def partition(self) -> None:
        """Nothing crosses the veth (both directions) until `heal`."""
        for ns, _dev, peer in self._ends():
            self.nft(ns, "flush chain netdev rcfault in")
            self.nft(ns, f"add rule netdev rcfault in ip saddr {peer} drop")
        self.faults["partition"] = 1.0

    def heal(self) -> None:
        for ns, _dev, _peer in self._ends():
            self.nft(ns, "flush chain netdev rcfault in")
        self.faults.pop("partition", None)
        self.faults.pop("loss_pct", None)

    def rate(self, mbit: float, burst_bytes: int = 16_000, latency_ms: int = 400) -> None:
        """Cap each direction at `mbit` Mbit/s (token bucket on each end's egress)."""
        for ns, dev, _peer in self._ends():
            _run("ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root", "tbf",
                 "rate", f"{mbit * 1000:.0f}kbit", "burst", str(burst_bytes),
                 "latency", f"{latency_ms}ms")  # fmt: skip
        self.faults["rate_mbit"] = mbit
