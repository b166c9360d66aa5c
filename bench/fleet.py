"""How many robots can one edge serve? A fleet of light simulated robots against one edge daemon.

    nice -n 10 .venv/bin/python bench/fleet.py [--json] [--robots 10,50,100,200,300,400]
        [--rates 10,20,...] [--duration 40]
    .venv/bin/python bench/fleet.py record out/demo/demo.lcmlog   # once: the views fixture

Processes on 127.0.0.1, as in the demo: the project's LCM hub (`python -m lcmtypes.hub`), the edge
daemon (`python -m edge_server.daemon`, the shipped model, one worker per core, a fresh SQLite
map) and this load generator. Every simulated robot is its own LCM tcpq client (its own
connection through the hub, its own RC_VIEW_ACK.<id> / RC_RESULT.<id> channels) and replays the
views a real mission recorded (`bench/data/fleet_views.lcmlog`: the RC_VIEW messages of one demo
run — the agent's own segmentation and codec, no renderer per robot), behaving like the agent's
link: wait 0.5 s for the ack, re-send without one, on BUSY back off 0.2 s and re-send, at most 3
re-sends; then wait 15 s for the object's result. The views carry t_tol_ms = 0, so the gate never
asks the public cloud: this measures the edge alone.

Two sweeps: robots at **mission pace** (each robot sends one view every `pace` seconds — the
demo's own pace, from the recorded log, in robot time), N up; and the **offered view rate** with a
fixed fleet, up to saturation; then one row at 70 % of the measured capacity. Per row: views/s
answered, latency from the accepted send of an object's last view to its result (p50/p99), BUSY
acks, lost (views given up + objects without a result: must be 0), CPU (in cores) and RSS of the
edge (its loop process and its workers apart), the hub and this generator, and the edge's
recognition time per view (its /metrics histogram). `--json` prints the issue's JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import lcm  # noqa: E402
import psutil  # noqa: E402

from lcmtypes import channels  # noqa: E402
from lcmtypes import robocloud as rc  # noqa: E402
from lcmtypes.transport import no_delay  # noqa: E402

PY = sys.executable
ENV = dict(os.environ, PYTHONPATH=str(ROOT))
FIXTURE = ROOT / "bench" / "data" / "fleet_views.lcmlog"
ACK_TIMEOUT_S, BUSY_BACKOFF_S, MAX_RESENDS, RESULT_TIMEOUT_S = 0.5, 0.2, 3, 15.0
P99_GOAL_MS = 250.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---- the fixture ---------------------------------------------------------------------------------
def record(log_path: Path, out: Path, time_scale: float) -> dict[str, Any]:
    """Keep the first send of every non-skipped view of a demo log (and the mission's pace)."""
    seen: set[tuple[str, int]] = set()
    times: list[float] = []
    out.parent.mkdir(parents=True, exist_ok=True)
    src = lcm.EventLog(str(log_path), "r")
    dst = lcm.EventLog(str(out), "w", overwrite=True)
    for ev in src:
        if ev.channel != channels.RC_VIEW:
            continue
        v = rc.view_t.decode(ev.data)
        key = (str(v.request_id), int(v.view_index))
        if key in seen:
            continue
        seen.add(key)
        times.append(ev.timestamp / 1e6)
        if v.skipped:
            continue
        dst.write_event(ev.timestamp, ev.channel, ev.data)
    dst.close()
    span = (max(times) - min(times)) * time_scale if len(times) > 1 else 0.0
    meta = {
        "source": str(log_path),
        "views_sent": len(seen),
        "views_kept": sum(1 for _ in lcm.EventLog(str(out), "r")),
        "time_scale": time_scale,
        # robot time from the first view to the last, per view: the mission's pace
        "pace_s": span / max(1, len(times) - 1),
        "bytes": out.stat().st_size,
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def load_objects() -> list[list[Any]]:
    """The fixture's objects: each a list of its views (view_t), in view order, 4 views each."""
    by_req: dict[str, list[Any]] = {}
    for ev in lcm.EventLog(str(FIXTURE), "r"):
        v = rc.view_t.decode(ev.data)
        by_req.setdefault(str(v.request_id), []).append(v)
    objects = []
    for views in by_req.values():
        views.sort(key=lambda v: int(v.view_index))
        count = len(views)
        for k, v in enumerate(views):  # an object is as many views as were kept
            v.view_index, v.view_count, v.t_tol_ms = k, count, 0
        objects.append(views)
    return objects


# ---- processes -----------------------------------------------------------------------------------
class Proc:
    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log.open("w")
        self.p = subprocess.Popen(args, cwd=ROOT, env=ENV, stdout=self.log, stderr=self.log)
        self.ps = psutil.Process(self.p.pid)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.log.close()


def start_hub(tmp: Path, port: int) -> Proc:
    hub = Proc([PY, "-m", "lcmtypes.hub", "--port", str(port), "--max-clients", "2048"],
               tmp / "hub.log")  # fmt: skip
    for _ in range(200):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return hub
        time.sleep(0.05)
    raise RuntimeError("hub did not start")


def start_edge(
    tmp: Path, url: str, workers: int, nice: int, worker_nice: int, profile: str = ""
) -> tuple[Proc, int]:
    cfg = tmp / "edge.toml"
    cfg.write_text(
        f"""edge_id = "edge-fleet"
[link]
lcm_url = "{url}"
start_hub = false
[http]
port = 0
port_file = "{tmp / "edge.port"}"
[work]
model_dir = "{ROOT / "models" / "recognition"}"
workers = {workers}
worker_nice = {worker_nice}
view_timeout_s = 20.0
[map]
db_path = "{tmp / "map.sqlite"}"
[log]
file = "{tmp / "edge-daemon.log"}"
[cloud.latency]
db_path = ""
[cloud.service]
kind = "cloudsight"
base_url = "http://127.0.0.1:9"
"""
    )
    cmd = [PY, "-m", "edge_server.daemon", "--config", str(cfg)]
    if profile:  # the daemon's loop thread under cProfile (written when it stops)
        cmd = [
            PY,
            "-m",
            "cProfile",
            "-o",
            profile,
            "-m",
            "edge_server.daemon",
            "--config",
            str(cfg),
        ]
    if nice:
        cmd = ["nice", "-n", str(nice), *cmd]
    edge = Proc(cmd, tmp / "edge.log")
    port_file = tmp / "edge.port"
    for _ in range(1200):
        if port_file.exists() and port_file.read_text().strip():
            return edge, int(port_file.read_text())
        if edge.p.poll() is not None:
            raise RuntimeError((tmp / "edge.log").read_text()[-2000:])
        time.sleep(0.05)
    raise RuntimeError("edge did not start")


def http_get(port: int, path: str) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
        return str(r.read().decode())


def view_ms_histogram(port: int) -> tuple[float, float]:
    """(sum ms, count) of the edge's robocloud_view_ms histogram."""
    text = http_get(port, "/metrics")
    total = re.search(r"^robocloud_view_ms_sum (\S+)$", text, re.M)
    count = re.search(r"^robocloud_view_ms_count (\S+)$", text, re.M)
    return (float(total.group(1)) if total else 0.0, float(count.group(1)) if count else 0.0)


class CpuMeter:
    """CPU seconds and RSS of a process (and its children, split out) between two marks."""

    def __init__(self, ps: psutil.Process, exclude: set[int] | None = None) -> None:
        self.ps, self.exclude = ps, exclude or set()

    def sample(self) -> dict[str, float]:
        def cpu(p: psutil.Process) -> float:
            t = p.cpu_times()
            return float(t.user + t.system)

        out = {"main": cpu(self.ps), "children": 0.0, "rss": self.ps.memory_info().rss / 2**20}
        for ch in self.ps.children(recursive=True):
            try:
                if ch.pid in self.exclude or "resource_tracker" in " ".join(ch.cmdline()):
                    continue
                out["children"] += cpu(ch)
                out["rss"] += ch.memory_info().rss / 2**20
            except psutil.NoSuchProcess:
                continue
        return out


# ---- the simulated robots ------------------------------------------------------------------------
@dataclass
class Stats:
    latencies_ms: list[float] = field(default_factory=list)
    views_ok: int = 0
    views_answered: int = 0
    busy: int = 0
    resends: int = 0
    views_lost: int = 0
    objects: int = 0
    objects_lost: int = 0
    errors: int = 0
    last_result_s: float = 0.0


class SimRobot:
    """One robot: its own LCM connection and channels, the agent link's ack/re-send rules."""

    def __init__(self, name: str, url: str, loop: asyncio.AbstractEventLoop) -> None:
        self.name, self.loop = name, loop
        self.lc = lcm.LCM(url)
        no_delay(self.lc)  # as the agent's Bus does (Nagle off: docs/scale.md)
        self.acks: dict[tuple[str, int], asyncio.Future[int]] = {}
        self.results: dict[str, asyncio.Future[Any]] = {}
        self.lc.subscribe(channels.exact(channels.for_robot(channels.RC_VIEW_ACK, name)), self._ack)
        self.lc.subscribe(channels.exact(channels.for_robot(channels.RC_RESULT, name)), self._res)
        self.seq = 0
        loop.add_reader(self.lc.fileno(), self._readable)

    def _readable(self) -> None:
        try:
            self.lc.handle_timeout(0)
        except OSError:
            self.loop.remove_reader(self.lc.fileno())

    def _ack(self, _ch: str, data: bytes) -> None:
        m = rc.view_ack_t.decode(data)
        fut = self.acks.get((m.request_id, int(m.view_index)))
        if fut is not None and not fut.done():
            fut.set_result(int(m.status))

    def _res(self, _ch: str, data: bytes) -> None:
        m = rc.result_t.decode(data)
        fut = self.results.get(m.request_id)
        if fut is not None and not fut.done():
            fut.set_result(m)

    def publish(self, view: Any, request: str) -> None:
        view.header.robot_id, view.header.sender_id = self.name, self.name
        view.header.protocol = rc.header_t.PROTOCOL  # the recording's revision may be older
        view.header.seq, view.header.utime = self.seq, int(time.time() * 1e6)
        view.request_id = request
        self.seq += 1
        self.lc.publish(channels.RC_VIEW, view.encode())

    async def send_view(self, view: Any, request: str, stats: Stats) -> float | None:
        """The time of the accepted send, or None when the view was given up (lost)."""
        key = (request, int(view.view_index))
        for attempt in range(1 + MAX_RESENDS):
            fut: asyncio.Future[int] = self.loop.create_future()
            self.acks[key] = fut
            view.attempt = attempt
            t = time.perf_counter()
            self.publish(view, request)
            if attempt:
                stats.resends += 1
            try:
                status = await asyncio.wait_for(fut, ACK_TIMEOUT_S)
            except TimeoutError:
                continue
            if status in (rc.view_ack_t.STATUS_OK, rc.view_ack_t.STATUS_DUPLICATE):
                del self.acks[key]
                stats.views_ok += 1
                return t
            if status == rc.view_ack_t.STATUS_BAD_PAYLOAD:
                break
            stats.busy += 1
            await asyncio.sleep(BUSY_BACKOFF_S)
        self.acks.pop(key, None)
        stats.views_lost += 1
        return None

    async def mission_object(self, views: list[Any], request: str, start: float, pace_s: float,
                             stats: Stats) -> None:  # fmt: skip
        """Send an object's views at their times (open loop), then await its result."""
        self.results[request] = self.loop.create_future()
        stats.objects += 1
        accepted: float | None = None
        for k, view in enumerate(views):
            delay = start + k * pace_s - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            accepted = await self.send_view(view, request, stats)
            if accepted is None:
                break
        try:
            if accepted is None:
                raise TimeoutError
            res = await asyncio.wait_for(self.results[request], RESULT_TIMEOUT_S)
        except TimeoutError:
            stats.objects_lost += 1
            return
        finally:
            self.results.pop(request, None)
        now = time.perf_counter()
        stats.latencies_ms.append((now - accepted) * 1000.0)
        stats.views_answered += int(res.views_received)
        stats.last_result_s = max(stats.last_result_s, now)
        if res.error_code != rc.result_t.ERROR_NONE:
            stats.errors += 1

    def close(self) -> None:
        self.loop.remove_reader(self.lc.fileno())


async def run_row(robots: list[SimRobot], objects: list[list[Any]], pace_s: float,
                  duration_s: float, row_id: str) -> tuple[Stats, float]:  # fmt: skip
    """Every robot sends one view every pace_s (random phase) for duration_s, objects in turn."""
    stats = Stats()
    rng = random.Random(len(robots) * 1000 + int(pace_s * 1000))
    t0 = time.perf_counter() + 0.2
    tasks = []
    for r_idx, robot in enumerate(robots):
        phase = rng.uniform(0.0, pace_s)
        t, k = t0 + phase, 0
        while t < t0 + duration_s:
            views = objects[(r_idx + k) % len(objects)]
            request = f"{row_id}-{robot.name}-{k}"
            tasks.append(robot.mission_object(views, request, t, pace_s, stats))
            t += len(views) * pace_s
            k += 1
    await asyncio.gather(*tasks)
    return stats, time.perf_counter() - t0  # the row's real length (CPU shares, views/s)


def pct(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return round(s[min(len(s) - 1, int(q * len(s)))], 1)


def ping(reps: int = 5, n: int = 200) -> dict[str, Any]:
    """Round trips through the hub (one 3 KB message each way between two LCM clients), with
    LCM's default socket (Nagle on) and with TCP_NODELAY (what `Bus` sets): p50/p99 per rep."""
    import select

    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="fleet-ping-"))
    hub = start_hub(tmp, port)
    out: dict[str, Any] = {"default": [], "nodelay": []}
    try:
        for rep in range(reps):
            for mode in ("default", "nodelay"):
                a, b = lcm.LCM(f"tcpq://127.0.0.1:{port}"), lcm.LCM(f"tcpq://127.0.0.1:{port}")
                if mode == "nodelay":
                    no_delay(a), no_delay(b)
                got: list[float] = []
                tag = f"{mode}{rep}"
                b.subscribe(f"PING{tag}", lambda _c, d, b=b, tag=tag: b.publish(f"PONG{tag}", d))
                a.subscribe(f"PONG{tag}", lambda _c, _d, got=got: got.append(time.perf_counter()))
                time.sleep(0.3)
                rtt = []
                for _ in range(n):
                    k, t = len(got), time.perf_counter()
                    a.publish(f"PING{tag}", b"y" * 3000)
                    while len(got) == k and time.perf_counter() < t + 1.0:
                        ready, _, _ = select.select([a.fileno(), b.fileno()], [], [], 0.1)
                        for fd in ready:
                            (a if fd == a.fileno() else b).handle_timeout(0)
                    if len(got) > k:
                        rtt.append((got[-1] - t) * 1000.0)
                out[mode].append({"p50_ms": pct(rtt, 0.5), "p99_ms": pct(rtt, 0.99), "n": len(rtt)})
    finally:
        hub.stop()
    out["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    return out


# ---- the bench -----------------------------------------------------------------------------------
async def bench(args: argparse.Namespace) -> dict[str, Any]:
    meta = json.loads(FIXTURE.with_suffix(".json").read_text())
    objects = load_objects()
    pace = args.pace or float(meta["pace_s"])
    tmp = Path(tempfile.mkdtemp(prefix="fleet-"))
    port = free_port()
    url = f"tcpq://127.0.0.1:{port}"
    hub = start_hub(tmp, port)
    edge, http_port = start_edge(
        tmp, url, args.workers, args.edge_nice, args.worker_nice, args.edge_profile
    )
    loop = asyncio.get_running_loop()
    n_max = max([*args.robots, args.rate_robots])
    robots: list[SimRobot] = []
    gen = psutil.Process()
    rows: list[dict[str, Any]] = []
    try:
        health = json.loads(http_get(http_port, "/healthz"))
        cloud_pids = {int(c["pid"]) for c in health.get("cloud_io", {}).values() if "pid" in c}
        edge_cpu = CpuMeter(edge.ps, cloud_pids)
        hub_cpu = CpuMeter(hub.ps)
        for i in range(n_max):
            robots.append(SimRobot(f"r{i:04d}", url, loop))
        await asyncio.sleep(1.0)  # subscriptions reach the hub
        # warm-up: the workers compile their kernels on the first decode (not measured)
        await run_row(robots[:2], objects, 0.3, 2.0, "warm")

        async def idle() -> None:
            """Rows start on an idle edge: nothing queued, nothing open from the row before."""
            for _ in range(600):
                try:
                    st = json.loads(http_get(http_port, "/healthz"))
                except OSError:  # 503 while degraded: ask again
                    st = {"queue": -1}
                if st.get("queue", 0) == 0 and st.get("open_requests", 0) == 0:
                    return
                await asyncio.sleep(0.1)

        async def row(sweep: str, n: int, pace_s: float) -> dict[str, Any]:
            await idle()
            e0, h0, g0 = edge_cpu.sample(), hub_cpu.sample(), gen.cpu_times()
            v0 = view_ms_histogram(http_port)
            stats, wall = await run_row(robots[:n], objects, pace_s, args.duration, f"{sweep}{n}")
            e1, h1, g1 = edge_cpu.sample(), hub_cpu.sample(), gen.cpu_times()
            v1 = view_ms_histogram(http_port)
            n_views = max(1.0, v1[1] - v0[1])
            rec_ms = (v1[0] - v0[0]) / n_views
            loop_cpu_s = e1["main"] - e0["main"]
            workers_cpu_s = e1["children"] - e0["children"]
            out = {
                "sweep": sweep,
                "robots": n,
                "offered_views_per_s": round(n / pace_s, 2),
                "views_per_s": round(stats.views_answered / wall, 2),
                "p50_ms": pct(stats.latencies_ms, 0.5),
                "p99_ms": pct(stats.latencies_ms, 0.99),
                "busy": stats.busy,
                "lost": stats.views_lost + stats.objects_lost,
                "objects": stats.objects,
                "result_errors": stats.errors,
                "resends": stats.resends,
                "edge_cpu": round((loop_cpu_s + e1["children"] - e0["children"]) / wall, 3),
                "edge_loop_cpu": round(loop_cpu_s / wall, 3),
                "edge_workers_cpu": round((e1["children"] - e0["children"]) / wall, 3),
                "edge_rss_mb": round(e1["rss"], 1),
                "hub_cpu": round((h1["main"] - h0["main"]) / wall, 3),
                "generator_cpu": round((g1.user + g1.system - g0.user - g0.system) / wall, 3),
                "recognise_ms_per_view": round(rec_ms, 2),  # wall, in the worker
                "worker_cpu_ms_per_view": round(1000.0 * workers_cpu_s / n_views, 2),
                "edge_loop_ms_per_view": round(1000.0 * loop_cpu_s / n_views, 2),
                "views_recognised": int(n_views),
                "wall_s": round(wall, 1),
            }
            print(json.dumps(out), file=sys.stderr, flush=True)
            return out

        for n in args.robots:
            rows.append(await row("mission", n, pace))
        for rate in args.rates:
            rows.append(await row("rate", args.rate_robots, args.rate_robots / rate))
            if rows[-1]["lost"] and rows[-1]["busy"]:
                break  # saturated: beyond this nothing is learnt but more BUSY
        rate_rows = [r for r in rows if r["sweep"] == "rate" and r["lost"] == 0]
        capacity = max((r["views_per_s"] for r in rate_rows), default=0.0)
        if capacity:
            rows.append(await row("rate70", args.rate_robots, args.rate_robots / (0.7 * capacity)))
    finally:
        for r in robots:
            r.close()
        edge.stop()
        hub.stop()
    mission_ok = [
        r["robots"] for r in rows
        if r["sweep"] == "mission" and r["lost"] == 0 and (r["p99_ms"] or 1e9) <= P99_GOAL_MS
    ]  # fmt: skip
    # per-view recognition time: the workers' CPU per view (wall time in a worker includes
    # waiting for a core on a shared machine), over the rows that recognised >= 100 views
    busy_rows = [r for r in rows if r["views_recognised"] >= 100]
    rec = [r["worker_cpu_ms_per_view"] for r in busy_rows]
    rec_ms = statistics.median(rec) if rec else 0.0
    cores = os.cpu_count() or 1
    loops = [r["edge_loop_ms_per_view"] / r["worker_cpu_ms_per_view"] for r in busy_rows
             if r["worker_cpu_ms_per_view"] > 0]  # fmt: skip
    return {
        "rows": rows,
        "max_robots_ok": max(mission_ok, default=0),
        "capacity_views_per_s": capacity,
        "ideal_views_per_s": round(cores * 1000.0 / rec_ms, 1) if rec_ms else None,
        "worker_cpu_ms_per_view_median": round(rec_ms, 2),
        # the edge's own CPU (its loop process: LCM, acks, fusion, map, HTTP) per view, as a
        # share of the recognition CPU per view: [min, max] over the rows
        "edge_loop_share_of_recognition": [round(min(loops), 3), round(max(loops), 3)]
        if loops
        else None,
        "pace_s": pace,
        "workers": args.workers or cores,
        "worker_nice": args.worker_nice,
        "edge_nice": args.edge_nice,
        "bench_nice": os.nice(0),
        "cores": cores,
        "duration_s": args.duration,
        "loadavg": [round(x, 2) for x in os.getloadavg()],
        "command": " ".join(sys.argv),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd")
    rec = sub.add_parser("record", help="build the views fixture from a demo's LCM log")
    rec.add_argument("log", type=Path)
    rec.add_argument("--time-scale", type=float, default=4.0, help="the demo's --time-scale")
    sub.add_parser("ping", help="round trips through the hub, Nagle on vs TCP_NODELAY")
    p.add_argument("--json", action="store_true")
    p.add_argument("--robots", default="10,50,100,200,300,400")
    p.add_argument("--rates", default="10,15,20,25,30,40,50,60")
    p.add_argument("--rate-robots", type=int, default=30, help="the fleet of the rate sweep")
    p.add_argument("--duration", type=float, default=20.0, help="s of sending per row")
    p.add_argument(
        "--pace", type=float, default=0.0, help="s between a robot's views (0: the log's)"
    )
    p.add_argument("--workers", type=int, default=0)
    p.add_argument("--edge-nice", type=int, default=0, help="nice -n for the edge (relative)")
    p.add_argument("--edge-profile", default="", help="write the edge's cProfile stats here")
    p.add_argument("--worker-nice", type=int, default=10, help="work.worker_nice (shipped: 10)")
    args = p.parse_args()
    if args.cmd == "record":
        print(json.dumps(record(args.log, FIXTURE, args.time_scale), indent=1))
        return
    if args.cmd == "ping":
        print(json.dumps(ping(), indent=1))
        return
    args.robots = [int(x) for x in args.robots.split(",") if x]
    args.rates = [float(x) for x in args.rates.split(",") if x]
    out = asyncio.run(bench(args))
    if args.json:
        print(json.dumps(out, indent=1))
        return
    cols = ("sweep", "robots", "offered_views_per_s", "views_per_s", "p50_ms", "p99_ms", "busy",
            "lost", "edge_cpu", "edge_loop_cpu", "edge_rss_mb", "hub_cpu",
            "generator_cpu")  # fmt: skip
    print(" ".join(f"{c:>12}" for c in cols))
    for r in out["rows"]:
        print(" ".join(f"{r[c]!s:>12}" for c in cols))
    print({k: v for k, v in out.items() if k != "rows"})


if __name__ == "__main__":
    main()
