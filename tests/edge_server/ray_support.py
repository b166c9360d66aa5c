"""A local two-node Ray cluster inside a private network namespace (tests and bench/ray.py).

Why a namespace: Ray 2.60 on a host with an external interface binds its GCS and raylets to all
interfaces (`*:PORT`) and the autoscaler monitor to 0.0.0.0 even with
`--node-ip-address=127.0.0.1` (measured here with `ss -ltnp`; there is no bind-address option
for them). Inside a namespace that holds nothing but its own loopback, nothing can be reached
from outside whatever Ray binds, and `ss` there shows every listener on 127.0.0.1. The drivers
(the test cases, the bench) run inside the same namespace (`ip netns exec`).

Both nodes: `--node-ip-address=127.0.0.1 --num-cpus=1`, a 100 MB object store, no dashboard,
`--disable-usage-stats` plus RAY_USAGE_STATS_ENABLED=0, the head's temp dir under the caller's
path (the worker node shares it). Stopping kills exactly the processes in the namespace (by
pid, from `ip netns pids`), then deletes the namespace.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
OBJECT_STORE_BYTES = 100 * 1000 * 1000
HEAD_PORT = 6380  # inside the namespace: no other process can hold it
ADDRESS = f"127.0.0.1:{HEAD_PORT}"


@dataclass(frozen=True)
class Cluster:
    ns: str
    address: str
    temp_dir: Path

    def prefix(self) -> list[str]:
        return ["ip", "netns", "exec", self.ns]


def why_not() -> str | None:
    """Why a cluster cannot be started here (None: it can)."""
    if os.geteuid() != 0:
        return "needs root for `ip netns add`"
    if shutil.which("ip") is None:
        return "needs iproute2 (`ip`)"
    if not (Path(sys.executable).parent / "ray").is_file():
        return "needs Ray (pip install '.[scale]')"
    return None


def env() -> dict[str, str]:
    """The environment of the cluster and its drivers: usage stats off, this tree importable."""
    e = dict(os.environ)
    e["RAY_USAGE_STATS_ENABLED"] = "0"
    e["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), e.get("PYTHONPATH", "")) if p)
    e.pop("RAY_ADDRESS", None)
    return e


def _ray(ns: str, *args: str) -> None:
    cmd = ["ip", "netns", "exec", ns, str(Path(sys.executable).parent / "ray"), "start", *args]
    res = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=180)
    if res.returncode != 0:
        raise RuntimeError(f"ray start failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")


def _common() -> list[str]:
    return [
        "--node-ip-address=127.0.0.1",
        "--num-cpus=1",
        f"--object-store-memory={OBJECT_STORE_BYTES}",
        "--disable-usage-stats",
    ]


def listeners(ns: str) -> list[tuple[str, str]]:
    """(local address:port, process) of every TCP/UDP socket listening in the namespace."""
    out = subprocess.run(
        ["ip", "netns", "exec", ns, "ss", "-ltunpH"], capture_output=True, text=True, check=True
    ).stdout
    rows = []
    for line in out.splitlines():
        f = line.split()
        if len(f) >= 5:
            rows.append((f[4], " ".join(f[6:])))
    return rows


def is_loopback(addr: str) -> bool:
    host = addr.rsplit(":", 1)[0].strip("[]")
    return (
        host.startswith("127.")
        or host in ("::1", "::ffff:127.0.0.1")
        or (host.startswith("::ffff:127."))
    )


def _stop(ns: str) -> None:
    def pids() -> list[int]:
        res = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
        return [int(p) for p in res.stdout.split()]

    for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        for pid in pids():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + wait_s
        while pids() and time.monotonic() < deadline:
            time.sleep(0.2)
    subprocess.run(["ip", "netns", "del", ns], check=False, capture_output=True)


@contextlib.contextmanager
def local_cluster(tmp: Path) -> Iterator[Cluster]:
    """Two Ray nodes (head + worker) in a new loopback-only namespace; removed afterwards."""
    ns = f"rc-ray-{uuid.uuid4().hex[:8]}"
    temp_dir = tmp / "ray"  # Ray's socket paths must stay short: keep `tmp` short
    temp_dir.mkdir(parents=True, exist_ok=True)
    subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True)
    try:
        subprocess.run(["ip", "-n", ns, "link", "set", "lo", "up"], check=True)
        _ray(ns, "--head", f"--port={HEAD_PORT}", "--include-dashboard=false",
             f"--temp-dir={temp_dir}", *_common())  # fmt: skip
        _ray(ns, f"--address={ADDRESS}", *_common())
        yield Cluster(ns, ADDRESS, temp_dir)
    finally:
        _stop(ns)
