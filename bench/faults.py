"""The fault campaign (issue 22): the system over a bad network, with faults injected mid-mission.

    .venv/bin/python bench/faults.py --json                  # every row, table + JSON
    .venv/bin/python bench/faults.py --resume --json         # skip the rows already in --results
    .venv/bin/python bench/faults.py --rows loss5 hub_restart --json
    .venv/bin/python bench/faults.py --list

Each row builds the two-namespace lab (tests/netlab.py: robot and edge joined by one veth pair),
starts in the edge namespace the project's hub (tcpq rows: bound on the veth with an allow-list
and a robot token), the public-cloud simulator and the real edge daemon (fresh map database), and
in the robot namespace the robot: the agent's own `EdgeLink` (acks, bounded re-sends, result
polls) replaying the views of a recorded demo mission (`python -m edge_server.demo`, recorded once
into out/faults/demo/demo.lcmlog) as new objects, paced like views between viewpoints but without
the driving. The `agent_kill` row instead drives the emulated base with the real agent daemon and
kills it. A watcher on the edge's side of the bus records what the edge acknowledged and answered.

Per row (one JSON object appended to --results as soon as the row ends, so a stopped campaign
resumes with --resume):
    objects      objects the robot started
    answered     objects for which the robot received a fused result_t (label, unknown or error)
    labelled     answered with a label (source mission/public/learned, no error code)
    lost         objects the edge accepted (a view acknowledged OK) but never answered, and objects
                 the edge accepted that the robot never reported (its process died mid-object)
    duplicated   objects the edge answered with two different fused results (re-sent copies of
                 one result are not duplicates)
    unanswered   objects with a view acknowledged by the edge but no result at the robot
    recover_s    after the fault ended (heal, restart): seconds to the robot's next result
    wheels_stop_s  agent_kill: seconds from the agent's death to both emulated wheels at rest
    rss_growth   soak: the edge daemon's RSS at the end over its RSS after the warm-up (a sixth
                 of the soak, at most 5 min), minus 1
An object whose views all went unacknowledged ends on the robot as an explicit `no_ack` error:
objects - answered - unanswered of them (not silent: the robot logs and counts it).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

OUT = ROOT / "out" / "faults"
DEMO_LOG = OUT / "demo" / "demo.lcmlog"
UDPM_URL = "udpm://239.255.76.67:7667?ttl=1"
UDPM_INNER_URL = "udpm://239.255.76.68:7668?ttl=0"
HUB_PORT = 7700
TOKEN = "faults-bench-token-0123456789abcdef"
KEYS = (
    "fault",
    "transport",
    "objects",
    "answered",
    "labelled",
    "lost",
    "duplicated",
    "unanswered",
    "recover_s",
    "wheels_stop_s",
    "rss_growth",
)


@dataclass(frozen=True)
class Row:
    name: str
    fault: str
    transport: str
    loss_pct: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    reorder: float = 0.0
    rate_mbit: float = 0.0
    event: str = ""  # partition | hub_restart | edge_kill | disk_full (mid-mission)
    cloud: tuple[str, ...] = ()  # simulator fault flags
    objects: int = 16
    extra: dict[str, float] = field(default_factory=dict)


SOAK_CLOUD = ("http-503=0.05", "http-429=0.05", "hang=0.02", "malformed=0.02")


def _rows() -> list[Row]:
    rows: list[Row] = []
    for t in ("tcpq", "udpm"):
        rows.append(Row(f"none_{t}", "none", t))
        for p in (1, 5, 20):
            rows.append(Row(f"loss{p}_{t}", f"loss {p} %", t, loss_pct=p))
        rows.append(Row(f"delay100_{t}", "delay 100 ± 20 ms", t, delay_ms=100, jitter_ms=20))
        rows.append(Row(f"delay500_{t}", "delay 500 ± 100 ms", t, delay_ms=500, jitter_ms=100))
        rows.append(Row(f"rate1_{t}", "1 Mbit/s cap", t, rate_mbit=1.0))
        rows.append(Row(f"partition_{t}", "10 s partition mid-mission", t, event="partition"))
        rows.append(Row(f"edge_kill_{t}", "edge kill -9 mid-mission", t, event="edge_kill"))
    rows.append(
        Row(
            "reorder_udpm",
            "reordering 10 % by 50 ms (delay 20 ms)",
            "udpm",
            delay_ms=20,
            reorder=0.1,
        )
    )
    rows.append(Row("hub_restart_tcpq", "hub restart mid-mission", "tcpq", event="hub_restart"))
    for flag, name in (
        ("http-503", "5xx"),
        ("http-429", "429"),
        ("hang", "hang"),
        ("malformed", "garbage"),
    ):
        rows.append(Row(f"cloud_{name}", f"public cloud {name}", "tcpq", cloud=(flag,)))
    rows.append(Row("disk_full", "disk full under the map database", "tcpq", event="disk_full"))
    rows.append(Row("agent_kill", "agent killed mid-drive", "serial", objects=0))
    rows.append(
        Row(
            "soak",
            "soak: 2 robots, random faults",
            "tcpq",
            event="soak",
            cloud=SOAK_CLOUD,
            extra={"minutes": 30.0},
        )
    )
    return rows


ROWS = {r.name: r for r in _rows()}


# ------------------------------------------------------------------------------------------------
# robot side (runs in the robot namespace): replay a recorded mission's views through EdgeLink
# ------------------------------------------------------------------------------------------------
def recorded_objects(log_path: Path) -> list[list[bytes]]:
    """The encoded first sends of every object's views in a demo log, in order."""
    import lcm

    from lcmtypes.robocloud import view_t

    objs: dict[str, list[bytes]] = {}
    log = lcm.EventLog(str(log_path), "r")
    with contextlib.suppress(OSError):  # reading past the end raises (DESIGN.md §10)
        for ev in log:
            if ev.channel != "RC_VIEW":
                continue
            v = view_t.decode(ev.data)
            if v.attempt == 0:
                objs.setdefault(v.request_id, []).append(ev.data)
    return [vs for vs in objs.values() if vs]


def robot_main(a: argparse.Namespace) -> int:
    from agent.config import LinkConfig
    from agent.link import ACKED, DUPLICATE, EdgeLink
    from agent.messages import Stamper
    from lcmtypes import channels
    from lcmtypes.robocloud import result_t, view_t
    from lcmtypes.transport import Bus

    objs = recorded_objects(Path(a.views))
    bus = Bus(a.url)
    stamper = Stamper(a.robot_id)
    cfg = LinkConfig(result_timeout_s=a.result_timeout_s, hub_token_file=a.token_file or "")
    link = EdgeLink(bus, stamper, cfg)
    seen: dict[str, set[tuple[int, int]]] = defaultdict(set)
    got_at: dict[str, float] = {}

    def on_result(m: Any) -> None:
        seen[m.request_id].add((int(m.header.seq), int(m.header.utime)))
        got_at.setdefault(m.request_id, time.time())

    bus.subscribe(
        channels.exact(channels.for_robot(channels.RC_RESULT, a.robot_id)), result_t, on_result
    )
    out = open(a.report, "a")  # noqa: SIM115 - one line per object, flushed
    end = time.monotonic() + a.duration_s if a.duration_s else None
    i = 0
    while (end is None and i < a.objects) or (end is not None and time.monotonic() < end):
        views = objs[i % len(objs)]
        rid = f"{a.robot_id}-{a.run_id}-{i}"
        t0 = time.time()
        statuses = []
        for k, data in enumerate(views):
            v = view_t.decode(data)
            v.request_id = rid
            res = link.send_view(v)
            statuses.append(res.status)
            if k < len(views) - 1:
                link.pump(a.pace_s)
        row: dict[str, Any] = {"request_id": rid, "t0": t0, "views": statuses}
        if any(s in (ACKED, DUPLICATE) for s in statuses):
            r = link.await_result(rid)
            if r is not None:
                row["result"] = {
                    "label": r.label,
                    "source": int(r.source),
                    "error_code": int(r.error_code),
                    "t": got_at.get(rid, time.time()),
                }
            else:
                row["result"] = None
        else:
            row["result"] = None
            row["error"] = "no_ack"
        link.pump(0.2)
        link.close_request(rid)
        row["results_received"] = len(seen.get(rid, ()))
        out.write(json.dumps(row) + "\n")
        out.flush()
        i += 1
    out.write(json.dumps({"counters": dict(link.counters)}) + "\n")
    out.close()
    return 0


# ------------------------------------------------------------------------------------------------
# edge side watcher: what the edge acknowledged and answered
# ------------------------------------------------------------------------------------------------
def watch_main(a: argparse.Namespace) -> int:
    from lcmtypes import channels
    from lcmtypes.robocloud import result_t, view_ack_t
    from lcmtypes.transport import Bus

    acks: dict[str, int] = defaultdict(int)
    results: dict[str, set[tuple[int, int, str]]] = defaultdict(set)

    def on_ack(m: Any) -> None:
        if m.status == view_ack_t.STATUS_OK:
            acks[m.request_id] += 1

    def on_result(m: Any) -> None:
        results[m.request_id].add((int(m.header.seq), int(m.header.utime), str(m.label)))

    def connect() -> Bus:
        bus = Bus(a.url)
        bus.subscribe(channels.any_robot(channels.RC_VIEW_ACK), view_ack_t, on_ack)
        bus.subscribe(channels.any_robot(channels.RC_RESULT), result_t, on_result)
        return bus

    bus = connect()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print("READY", flush=True)
    while not stop.is_set():
        try:
            bus.handle(0.1)
        except OSError:  # the hub restarted: a client that never publishes must reconnect itself
            time.sleep(0.2)
            with contextlib.suppress(Exception):
                bus.close()
            with contextlib.suppress(Exception):
                bus = connect()
    doc = {"acks_ok": dict(acks), "results": {k: sorted(v) for k, v in results.items()}}
    Path(a.out).write_text(json.dumps(doc))
    return 0


# ------------------------------------------------------------------------------------------------
# orchestration (host side)
# ------------------------------------------------------------------------------------------------
def ensure_recording() -> Path:
    if not DEMO_LOG.exists():
        print("faults: recording a demo mission once (out/faults/demo)", file=sys.stderr)
        subprocess.run(
            [sys.executable, "-m", "edge_server.demo", "--out", str(DEMO_LOG.parent)],
            cwd=ROOT,
            check=True,
            stdout=subprocess.DEVNULL,
        )
    return DEMO_LOG


def edge_toml(d: Path, url: str, cloud_url: str, db_dir: Path) -> str:
    return f"""edge_id = "edge-faults"
[link]
lcm_url = "{url}"
start_hub = false
[http]
host = "127.0.0.1"
port = 0
port_file = "{d / "edge.port"}"
[work]
model_dir = "{ROOT / "models" / "recognition"}"
workers = 0
view_timeout_s = 5.0
[map]
db_path = "{db_dir / "edge-map.sqlite"}"
merge_radius_m = 0.5
[log]
file = "{d / "edge.log"}"
[cloud.latency]
cold_start_ms = 640.0
db_path = "{d / "cloud-latency.sqlite"}"
[cloud.service]
kind = "cloudsight"
base_url = "{cloud_url}"
first_poll_ms = 100.0
poll_interval_ms = 100.0
"""


def rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


class Site:
    """One row's processes: lab, hub, cloud simulator, edge daemon, watcher, relay, robots."""

    def __init__(self, row: Row, d: Path) -> None:
        from tests.netlab import EDGE_IP, NetLab

        self.row, self.d = row, d
        self.lab = NetLab()
        self.edge_ip = EDGE_IP
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
        self.edge_url = f"tcpq://127.0.0.1:{HUB_PORT}" if row.transport == "tcpq" else UDPM_URL
        self.db_dir = d
        self.rss: list[tuple[float, int]] = []

    def start(
        self, name: str, side: str, args: list[str], ready: str = ""
    ) -> subprocess.Popen[str]:
        log = open(self.d / f"{name}.log", "a")  # noqa: SIM115 - the child writes it
        p = subprocess.Popen(
            self.lab.python(side, *args),
            cwd=ROOT,
            env=self.env,
            text=True,
            stdout=subprocess.PIPE if ready else log,
            stderr=log,
        )
        if ready:
            assert p.stdout is not None
            line = p.stdout.readline().strip()
            if not line.startswith(ready):
                raise RuntimeError(f"{name} did not start: {line!r}; see {self.d / name}.log")
            self.procs[name + ".line"] = p  # keep the pipe referenced
            p.ready_line = line  # type: ignore[attr-defined]
        self.procs[name] = p
        return p

    def stop(self, name: str, sig: int = signal.SIGTERM) -> None:
        p = self.procs.pop(name, None)
        self.procs.pop(name + ".line", None)
        if p is None or p.poll() is not None:
            return
        p.send_signal(sig)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    def start_hub(self) -> None:
        tokens = self.d / "hub-tokens"
        tokens.write_text(f"robots {TOKEN}\n")
        tokens.chmod(0o600)
        self.start(
            "hub",
            "edge",
            [
                "-m",
                "lcmtypes.hub",
                "--port",
                str(HUB_PORT),
                "--host",
                self.edge_ip,
                "--host",
                "127.0.0.1",
                "--allow",
                "10.78.0.0/24",
                "--tokens",
                str(tokens),
            ],
        )
        self._wait_port()

    def _wait_port(self) -> None:
        code = (
            f"import socket,time\nfor _ in range(200):\n    try:\n        "
            f"socket.create_connection(('127.0.0.1', {HUB_PORT}), 0.2).close(); break\n"
            f"    except OSError: time.sleep(0.05)\n"
        )
        subprocess.run([*self.lab.prefix("edge"), sys.executable, "-c", code], check=True)

    def start_edge(self) -> None:
        (self.d / "edge.port").unlink(missing_ok=True)
        p = self.start(
            "edge", "edge", ["-m", "edge_server.daemon", "--config", str(self.d / "edge.toml")]
        )
        deadline = time.monotonic() + 600
        while not (self.d / "edge.port").exists():
            if p.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"edge daemon did not start; see {self.d / 'edge.log'}")
            time.sleep(0.1)

    def up(self) -> None:
        row = self.row
        self.lab.up()
        if row.transport == "tcpq" or row.event == "soak":
            self.start_hub()
        cloud_args = ["-m", "edge_server.cloud.simulator", "--port", "0", "--scale", "0.05"]
        for flag in row.cloud:  # "name" (every call) or "name=probability"
            name, _, p = flag.partition("=")
            cloud_args += [f"--fault-{name}", p or "1.0"]
        sim = self.start("cloud", "edge", cloud_args, ready="listening ")
        cloud_url = sim.ready_line.split()[1]  # type: ignore[attr-defined]
        (self.d / "edge.toml").write_text(edge_toml(self.d, self.edge_url, cloud_url, self.db_dir))
        self.start_edge()
        self.start(
            "watch",
            "edge",
            [
                str(ROOT / "bench" / "faults.py"),
                "watch",
                "--url",
                self.edge_url,
                "--out",
                str(self.d / "watch.json"),
            ],
            ready="READY",
        )
        self.robot_url = self._robot_path()
        if row.loss_pct:
            self.lab.loss(row.loss_pct)
        if row.rate_mbit:
            self.lab.rate(row.rate_mbit)

    def _robot_path(self) -> str:
        from tests.netlab import ROBOT_IP

        row = self.row
        relay = row.delay_ms or row.jitter_ms or row.reorder
        if row.transport == "udpm":
            if not relay:
                return UDPM_URL
            self.start(
                "relay",
                "robot",
                [
                    "-m",
                    "tests.netrelay",
                    "udpm",
                    "--outer-if",
                    ROBOT_IP,
                    "--delay-ms",
                    str(row.delay_ms),
                    "--jitter-ms",
                    str(row.jitter_ms),
                    "--reorder",
                    str(row.reorder),
                ],
                ready="READY",
            )
            return UDPM_INNER_URL
        direct = f"tcpq://{self.edge_ip}:{HUB_PORT}"
        if not relay:
            return direct
        self.start(
            "relay",
            "robot",
            [
                "-m",
                "tests.netrelay",
                "tcp",
                "--listen",
                f"127.0.0.1:{HUB_PORT}",
                "--to",
                f"{self.edge_ip}:{HUB_PORT}",
                "--delay-ms",
                str(row.delay_ms),
                "--jitter-ms",
                str(row.jitter_ms),
            ],
            ready="READY",
        )
        return f"tcpq://127.0.0.1:{HUB_PORT}"

    def start_robot(self, robot_id: str, objects: int, duration_s: float = 0.0) -> None:
        tok = self.d / f"{robot_id}.token"
        tok.write_text(TOKEN)
        tok.chmod(0o600)
        self.start(
            f"robot-{robot_id}",
            "robot",
            [
                str(ROOT / "bench" / "faults.py"),
                "robot",
                "--url",
                self.robot_url,
                "--views",
                str(DEMO_LOG),
                "--robot-id",
                robot_id,
                "--run-id",
                self.d.name,
                "--objects",
                str(objects),
                "--duration-s",
                str(duration_s),
                "--report",
                str(self.d / f"{robot_id}.jsonl"),
                "--token-file",
                str(tok) if self.robot_url.startswith("tcpq") else "",
            ],
        )

    def sample_rss(self) -> None:
        p = self.procs.get("edge")
        if p is not None and p.poll() is None:
            self.rss.append((time.time(), rss_kb(p.pid)))

    def down(self) -> None:
        for name in [n for n in self.procs if not n.endswith(".line")][::-1]:
            self.stop(name)
        self.lab.down()


def _reports(d: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    objs, counters = [], {}
    for f in sorted(d.glob("r*.jsonl")):
        for line in f.read_text().splitlines():
            doc = json.loads(line)
            if "counters" in doc:
                counters[f.stem] = doc["counters"]
            else:
                objs.append(doc)
    return objs, counters


def score(
    d: Path, fault_end: float | list[float] | None, rss: list[tuple[float, int]]
) -> dict[str, Any]:
    objs, counters = _reports(d)
    watch = json.loads((d / "watch.json").read_text()) if (d / "watch.json").exists() else {}
    acks, results = watch.get("acks_ok", {}), watch.get("results", {})
    answered = [o for o in objs if o.get("result")]
    labelled = [
        o
        for o in answered
        if o["result"]["error_code"] == 0
        and o["result"]["source"] in (0, 1, 3)
        and o["result"]["label"] != "unknown"
    ]
    lost = [
        o
        for o in objs
        if acks.get(o["request_id"]) and not results.get(o["request_id"]) and not o.get("result")
    ]
    # a request the edge acknowledged but the robot never reported: the robot lost track of it
    # (its process died mid-object) — silent on the robot's side, so counted lost
    reported = {o["request_id"] for o in objs}
    lost += [{"request_id": r} for r in acks if r not in reported]
    dup = [
        o
        for o in objs
        if len({r[2] for r in results.get(o["request_id"], [])}) > 1
        or len({(r[0], r[1]) for r in results.get(o["request_id"], [])}) > 2
    ]
    acked_any = [o for o in objs if any(s in ("acked", "duplicate") for s in o["views"])]
    unanswered = [o for o in acked_any if not o.get("result")]
    ends = [fault_end] if isinstance(fault_end, float) else list(fault_end or [])
    each = []
    for end in ends:
        after = sorted(o["result"]["t"] for o in answered if o["result"]["t"] >= end)
        each.append(round(after[0] - end, 2) if after else None)
    recover = None if not each or None in each else max(x for x in each if x is not None)
    growth = None
    if len(rss) >= 2 and rss[0][1]:
        growth = round(rss[-1][1] / rss[0][1] - 1.0, 4)
    return {
        "objects": len(objs),
        "answered": len(answered),
        "labelled": len(labelled),
        "lost": len(lost),
        "duplicated": len(dup),
        "unanswered": len(unanswered),
        "recover_s": recover,
        "rss_growth": growth,
        "_no_ack_objects": sum(1 for o in objs if o.get("error") == "no_ack"),
        "_recover_s_each": each,
        "_counters": counters,
    }


def _wait(procs: list[subprocess.Popen[str]], timeout_s: float, tick: Callable[[], None]) -> None:
    end = time.monotonic() + timeout_s
    while any(p.poll() is None for p in procs):
        if time.monotonic() > end:
            raise RuntimeError("robot did not finish in time")
        tick()
        time.sleep(0.5)


def run_network_row(row: Row, d: Path) -> dict[str, Any]:
    site = Site(row, d)
    fault_end: float | list[float] | None = None
    try:
        site.up()
        robots = ["r1", "r2"] if row.event == "soak" else ["r1"]
        minutes = row.extra.get("minutes", 0.0)
        for r in robots:
            site.start_robot(r, row.objects, duration_s=minutes * 60.0)
        procs = [site.procs[f"robot-{r}"] for r in robots]
        last_rss = [0.0]

        def tick() -> None:
            if time.monotonic() - last_rss[0] > 5.0:
                last_rss[0] = time.monotonic()
                if (d / "r1.jsonl").exists():  # after the first answer: start-up is done
                    site.sample_rss()

        t_fault = 12.0
        if row.event == "soak":
            fault_end = soak(site, procs, minutes * 60.0, tick)
        elif row.event:
            _wait_until(procs, t_fault, tick)
            fault_end = inject(site, row.event)
        _wait(procs, 1800 + minutes * 60.0, tick)
        exits = [p.returncode for p in procs]
        # the edge may still fuse an object whose acks the robot never saw: its view timeout (5 s)
        # and the recognition, before the watcher stops
        time.sleep(10.0)
        site.sample_rss()
    finally:
        site.stop("watch")
        site.down()
    rss: list[tuple[float, int]] = []
    if row.event == "soak" and site.rss:  # growth after the warm-up (a sixth, at most 5 min)
        t_base = site.rss[0][0] + min(300.0, minutes * 10.0)
        rss = [x for x in site.rss if x[0] >= t_base]
    return score(d, fault_end, rss) | {"_robot_exit": exits}


def _wait_until(procs: list[subprocess.Popen[str]], s: float, tick: Callable[[], None]) -> None:
    end = time.monotonic() + s
    while time.monotonic() < end and any(p.poll() is None for p in procs):
        tick()
        time.sleep(0.2)


def inject(site: Site, event: str) -> float:
    """Inject one mid-mission fault; return the wall time (time.time()) it ended."""
    if event == "partition":
        site.lab.partition()
        time.sleep(10.0)
        site.lab.heal()
    elif event == "hub_restart":
        site.stop("hub", signal.SIGKILL)
        time.sleep(1.0)
        site.start_hub()
    elif event == "edge_kill":
        site.stop("edge", signal.SIGKILL)
        site.start_edge()
    elif event == "disk_full":
        fill = site.db_dir / "filler"
        with contextlib.suppress(OSError), open(fill, "wb") as f:
            while True:
                f.write(b"\0" * (1 << 20))
                f.flush()
        time.sleep(10.0)
        fill.unlink()
    return time.time()


def soak(
    site: Site, procs: list[subprocess.Popen[str]], seconds: float, tick: Callable[[], None]
) -> list[float]:
    """Random faults from the list every 60-120 s until the robots finish (and the public
    cloud's own random faults, SOAK_CLOUD, throughout); the end time of every fault."""
    rng = random.Random(22)
    ends: list[float] = []
    end = time.monotonic() + seconds
    log = open(site.d / "soak-faults.log", "a")  # noqa: SIM115
    while time.monotonic() < end - 90 and any(p.poll() is None for p in procs):
        _wait_until(procs, rng.uniform(60, 120), tick)
        kind = rng.choice(["loss5", "rate0.5", "partition", "rate1", "hub_restart", "edge_kill"])
        log.write(f"{time.time():.1f} {kind}\n")
        log.flush()
        if kind in ("partition", "hub_restart", "edge_kill"):
            ends.append(inject(site, kind))
            continue
        if kind == "loss5":
            site.lab.loss(5.0)
        elif kind == "rate1":
            site.lab.rate(1.0)
        else:  # a slower cap with a deep queue: up to a second of queueing delay
            site.lab.rate(0.5, latency_ms=1000)
        _wait_until(procs, 30.0, tick)
        site.lab.clear()
        ends.append(time.time())
    return ends


@contextlib.contextmanager
def small_disk(d: Path, mb: int) -> Iterator[Path]:
    """A small tmpfs for the map database (disk-full row); unmounted afterwards."""
    mnt = d / "disk"
    mnt.mkdir(exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={mb}m", "tmpfs", str(mnt)], check=True)
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def agent_kill_row(d: Path, runs: int = 5) -> dict[str, Any]:
    """The real agent daemon drives the emulated base (real time, a pty) in its survey turn and
    is killed with SIGKILL; wheels_stop_s runs from sending the kill to both emulated wheels at
    rest (the emulator's own wheel state, decelerating at its 1 m/s² limit). The worst of `runs`;
    every run in `_wheels_stop_runs`. No systemd: the agent's wheel guard is what stops it."""
    import socket as _socket

    from firmware_bridge.emulator import Create2Emulator
    from firmware_bridge.sim.camera import SimulatedCamera
    from firmware_bridge.sim.server import CameraServer
    from firmware_bridge.sim.world import load_world
    from lcmtypes.transport import ensure_hub

    world = load_world(ROOT / "tests" / "agent" / "data" / "two_objects.toml")
    times, speeds = [], []
    for i in range(runs):
        with _socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            url = f"tcpq://127.0.0.1:{s.getsockname()[1]}"
        hub = ensure_hub(url)
        emu = Create2Emulator(seed=i, time_scale=1.0, start_pose=world.start)
        port = emu.start()
        cam = SimulatedCamera(world, emu.true_pose, rate_hz=None, seed=1, threads=1)
        server = CameraServer(cam, f"unix:{d / f'camera{i}.sock'}").start()
        cfg = d / "agent.toml"
        cfg.write_text(
            f'[agent]\nrobot_id = "kill{i}"\nlcm_url = "{url}"\n[base]\nport = "{port}"\n'
            f'time_scale = 1.0\nsettle_s = 0.0\n[camera]\nkind = "remote"\n'
            f'address = "{server.address}"\n'
        )
        log = open(d / f"agent{i}.log", "w")  # noqa: SIM115
        proc = subprocess.Popen(
            [sys.executable, "-m", "agent.daemon", "--config", str(cfg)],
            cwd=ROOT,
            stderr=log,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
        )
        try:
            end = time.monotonic() + 120
            while max(map(abs, emu.wheel_speeds())) < 0.1:  # mid-turn, wheels up to speed
                if proc.poll() is not None or time.monotonic() > end:
                    raise RuntimeError(f"the agent did not drive; see {d / f'agent{i}.log'}")
                time.sleep(0.005)
            speeds.append(max(map(abs, emu.wheel_speeds())))
            t_kill = time.monotonic()
            proc.kill()
            while max(map(abs, emu.wheel_speeds())) > 0.0:
                if time.monotonic() - t_kill > 10:
                    raise RuntimeError("wheels still turning 10 s after the agent died")
                time.sleep(0.001)
            times.append(round(time.monotonic() - t_kill, 3))
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            server.stop()
            emu.stop()
            if hub is not None:
                hub.stop()
    return {
        "objects": 0,
        "answered": 0,
        "labelled": 0,
        "lost": 0,
        "duplicated": 0,
        "unanswered": 0,
        "recover_s": None,
        "rss_growth": None,
        "wheels_stop_s": max(times),
        "_wheels_stop_runs": times,
        "_wheel_speed_at_kill_mps": [round(v, 3) for v in speeds],
    }


def run_row(row: Row, d: Path) -> dict[str, Any]:
    if row.name == "agent_kill":
        return agent_kill_row(d)
    if row.event == "disk_full":
        with small_disk(d, 8) as mnt:
            site_row = row
            d_db = mnt
            return _with_db(site_row, d, d_db)
    return run_network_row(row, d)


def _with_db(row: Row, d: Path, db: Path) -> dict[str, Any]:
    orig = Site.__init__

    def init(self: Site, r: Row, dd: Path) -> None:
        orig(self, r, dd)
        self.db_dir = db

    Site.__init__ = init  # type: ignore[method-assign]
    try:
        return run_network_row(row, d)
    finally:
        Site.__init__ = orig  # type: ignore[method-assign]


def load_results(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| fault | transport | objects | answered | labelled | lost | duplicated | unanswered "
        "| recover_s | wheels_stop_s | rss_growth | load |"
    )
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        vals = [r.get(k) for k in KEYS] + [r.get("load", "")]
        lines.append("| " + " | ".join("–" if v is None else str(v) for v in vals) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/faults.py", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd")
    r = sub.add_parser("robot")
    r.add_argument("--url", required=True)
    r.add_argument("--views", required=True)
    r.add_argument("--robot-id", default="r1")
    r.add_argument("--run-id", default="run")
    r.add_argument("--objects", type=int, default=16)
    r.add_argument("--duration-s", type=float, default=0.0)
    r.add_argument("--pace-s", type=float, default=0.5)
    r.add_argument("--result-timeout-s", type=float, default=60.0)
    r.add_argument("--report", required=True)
    r.add_argument("--token-file", default="")
    w = sub.add_parser("watch")
    w.add_argument("--url", required=True)
    w.add_argument("--out", required=True)
    ap.add_argument("--rows", nargs="*", default=None, help="row names (default: all)")
    ap.add_argument("--results", type=Path, default=ROOT / "docs" / "reliability_faults.jsonl")
    ap.add_argument("--resume", action="store_true", help="skip rows already in --results")
    ap.add_argument("--soak-minutes", type=float, default=30.0)
    ap.add_argument("--objects", type=int, default=None, help="objects per row (default 16)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--report", action="store_true", help="print the results file, run nothing")
    a = ap.parse_args(argv)

    def on_term(_sig: int, _frame: Any) -> None:
        raise SystemExit(143)  # runs the rows' clean-up (processes, namespaces, mounts)

    signal.signal(signal.SIGTERM, on_term)
    if a.cmd == "robot":
        return robot_main(a)
    if a.cmd == "watch":
        return watch_main(a)
    if a.list:
        for row in ROWS.values():
            print(f"{row.name:<18} {row.transport:<6} {row.fault}")
        return 0
    if a.report:
        rows = [x for x in load_results(a.results) if not a.rows or x["row"] in a.rows]
        if a.json:
            print(json.dumps({"rows": [{k: x.get(k) for k in KEYS} for x in rows]}, indent=1))
        else:
            print(table(rows))
        return 0
    from tests.netlab import unavailable

    if why := unavailable():
        print(f"faults: the lab cannot run here: {why}", file=sys.stderr)
        return 2
    ensure_recording()
    names = a.rows or list(ROWS)
    done = {x["row"] for x in load_results(a.results)} if a.resume else set()
    a.results.parent.mkdir(parents=True, exist_ok=True)
    for name in names:
        if name in done:
            continue
        row = ROWS[name]
        if name == "soak":
            label = row.fault.replace("soak", f"soak {a.soak_minutes:g} min")
            row = dataclasses.replace(row, fault=label, extra={"minutes": a.soak_minutes})
        if a.objects is not None and row.objects:
            row = dataclasses.replace(row, objects=a.objects)
        d = OUT / "rows" / f"{name}-{int(time.time())}"
        d.mkdir(parents=True)
        load = os.getloadavg()[0]
        t0 = time.monotonic()
        print(f"faults: {name} ({row.fault}, {row.transport}) ...", file=sys.stderr, flush=True)
        try:
            res = run_row(row, d)
        except Exception as exc:  # the row could not run (e.g. start-up on a loaded machine)
            print(f"faults: {name}: not run: {exc}", file=sys.stderr, flush=True)
            continue
        out = {
            "row": name,
            "fault": row.fault,
            "transport": row.transport,
            "wheels_stop_s": None,
        } | res
        out |= {
            "dir": str(d.relative_to(ROOT)),
            "seconds": round(time.monotonic() - t0, 1),
            "load": f"{load:.1f}-{os.getloadavg()[0]:.1f}",
        }
        with a.results.open("a") as f:
            f.write(json.dumps(out) + "\n")
        print(
            f"faults: {name}: " + json.dumps({k: out.get(k) for k in KEYS}),
            file=sys.stderr,
            flush=True,
        )
    rows = [x for x in load_results(a.results) if x["row"] in names]
    if a.json:
        print(json.dumps({"rows": [{k: x.get(k) for k in KEYS} for x in rows]}, indent=1))
    else:
        print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
