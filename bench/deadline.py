"""Deadline bench of the cloud phase transition (issue 8, "Must show: Deadline").

    .venv/bin/python bench/deadline.py [--json] [--requests 1000] [--concurrency 100]
        [--t-tol-ms 500] [--service google|cloudsight|both]

The public-cloud simulator runs in its own process (like the real Internet, it does not share
the edge's event loop). t_est is pinned below t_tol, so the gate asks for every doubtful object.

1. Slow: the simulator's latency is pinned *above* t_tol (1.02x, 1.5x, 4x t_tol, and a hanging
   service); every request must come back `unknown` by t_tol + 50 ms, measured from the
   decision, with `concurrency` requests in flight.
2. Fast: latency at 0.3x t_tol; the public label must arrive.
3. Leaks: after the runs, no task other than main is alive, the simulator reports no handler in
   flight, and (after session close) no TCP connection to the simulator is left ESTABLISHED.

Prints a table, or with --json one object with the issue's keys plus details.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge_server.cloud.config import CloudConfig, ServiceConfig  # noqa: E402
from edge_server.cloud.gate import LocalAnswer  # noqa: E402
from edge_server.cloud.http import make_session  # noqa: E402
from edge_server.cloud.latency import FixedEstimate  # noqa: E402
from edge_server.cloud.service import open_phase, open_phase_process  # noqa: E402

CROPS = ROOT / "tests" / "edge_server" / "payloads" / "crops"


@contextlib.asynccontextmanager
async def simulator(*extra: str) -> AsyncIterator[str]:
    """Start `python -m edge_server.cloud.simulator --port 0 ...`; yield its base URL."""
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "edge_server.cloud.simulator",
        "--port",
        "0",
        *extra,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=env,
        preexec_fn=_priority(0),  # the stand-in for the Internet: not the edge's priority
    )
    assert proc.stdout is not None
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), 30)
        m = re.search(rb"listening (http://\S+)", line)
        if not m:
            raise RuntimeError(f"simulator did not start: {line!r}")
        yield m.group(1).decode()
    finally:
        proc.terminate()
        await proc.wait()


def _priority(nice: int) -> Callable[[], None]:
    return lambda: os.setpriority(os.PRIO_PROCESS, 0, nice)


def established_to(port: int) -> int:
    """TCP connections in state ESTABLISHED to or from 127.0.0.1:`port` (Linux /proc)."""
    n = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError), open(table) as f:
            for row in f.readlines()[1:]:
                parts = row.split()
                local, remote, state = parts[1], parts[2], parts[3]
                ports = {int(local.rsplit(":", 1)[1], 16), int(remote.rsplit(":", 1)[1], 16)}
                if state == "01" and port in ports:
                    n += 1
    return n


async def run_batch(
    url: str, kind: str, n: int, concurrency: int, t_tol_ms: float, mode: str = "thread"
) -> tuple[list[float], list[str], dict[str, int], int]:
    """`n` doubtful objects through resolve() with `concurrency` workers.

    Returns (elapsed ms per request from the decision, sources, sim stats, leftover tasks).
    """
    crops = [p.read_bytes() for p in sorted(CROPS.glob("*.jpg"))]
    svc = ServiceConfig(
        kind=kind,  # type: ignore[arg-type]
        base_url=url,
        first_poll_ms=0.4 * t_tol_ms,  # CloudSight: poll rarely (docs: 1 Hz)
        poll_interval_ms=0.2 * t_tol_ms,
        max_concurrency=concurrency,
    )
    elapsed: list[float] = []
    sources: list[str] = []
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[int] = asyncio.Queue()
    for i in range(n):
        queue.put_nowait(i)
    async with make_session(concurrency) as session:
        cfg = CloudConfig(service=svc)
        if mode == "process":
            phase = await open_phase_process(cfg, estimator=FixedEstimate(1.0))
        else:
            phase = open_phase(
                cfg, session if mode == "loop" else None, estimator=FixedEstimate(1.0)
            )

        async def worker() -> None:
            while True:
                try:
                    i = queue.get_nowait()
                except asyncio.QueueEmpty:
                    return
                t0 = loop.time()
                r = await phase.transition.resolve(
                    LocalAnswer("mug", 0.2), crops[i % len(crops)], t_tol_ms
                )
                elapsed.append((loop.time() - t0) * 1000.0)
                sources.append(r.source)

        lag = [0.0]

        async def monitor() -> None:  # event-loop lag: how late a 5 ms sleep wakes up
            while True:
                t = loop.time()
                await asyncio.sleep(0.005)
                lag[0] = max(lag[0], (loop.time() - t - 0.005) * 1000.0)

        mon = loop.create_task(monitor())
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        mon.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await mon
        await asyncio.sleep(0.2)  # let both sides finish cancelling
        async with session.get(f"{url}/sim/stats") as resp:
            stats = await resp.json()
        stats["loop_lag_max_ms"] = lag[0]
        pending = phase.transition.pending_children  # requests still running 0.2 s after
        await phase.aclose()
        leftover = pending + len(
            [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        )
    return elapsed, sources, stats, leftover


async def bench(args: argparse.Namespace) -> dict[str, object]:
    kinds = ["google", "cloudsight"] if args.service == "both" else [args.service]
    t_tol = args.t_tol_ms
    slow_settings = [
        ("1.02x", ["--fixed-latency-s", f"{1.02 * t_tol / 1000}"]),
        ("1.5x", ["--fixed-latency-s", f"{1.5 * t_tol / 1000}"]),
        ("4x", ["--fixed-latency-s", f"{4 * t_tol / 1000}"]),
        ("hang", ["--fault-hang", "1.0"]),
    ]
    rows = []
    overruns: list[float] = []
    answered = 0
    total = 0
    leaked_tasks = 0
    leaked_conns = 0
    sim_in_flight = 0
    public_fast = 0
    fast_total = 0
    for kind in kinds:
        for name, extra in slow_settings:
            async with simulator(*extra) as url:
                el, src, stats, left = await run_batch(
                    url, kind, args.requests, args.concurrency, t_tol, args.dispatcher
                )
                port = int(url.rsplit(":", 1)[1])
                await asyncio.sleep(0.3)
                conns = established_to(port)
            ov = np.array(el) - t_tol
            ok = sum(1 for s, e in zip(src, el, strict=True) if s == "unknown" and e <= t_tol + 50)
            overruns.extend(ov.tolist())
            answered += ok
            total += len(el)
            leaked_tasks += left
            leaked_conns += conns
            sim_in_flight = max(sim_in_flight, int(stats["in_flight"]))
            rows.append(
                (
                    kind,
                    name,
                    len(el),
                    ok,
                    float(ov.max()),
                    float(np.percentile(ov, 99)),
                    left,
                    conns,
                    int(stats["in_flight"]),
                    stats["loop_lag_max_ms"],
                )
            )
        async with simulator("--fixed-latency-s", f"{0.3 * t_tol / 1000}") as url:
            el, src, stats, left = await run_batch(
                url, kind, args.fast_requests, args.concurrency, t_tol, args.dispatcher
            )
            public_fast += src.count("public")
            fast_total += len(src)
            leaked_tasks += left
            rows.append(
                (
                    kind,
                    "0.3x (fast)",
                    len(el),
                    src.count("public"),
                    float(np.max(np.array(el) - t_tol)),
                    float("nan"),
                    left,
                    0,
                    0,
                    stats["loop_lag_max_ms"],
                )
            )
    ov = np.array(overruns)
    return {
        "requests": args.requests,
        "concurrency": args.concurrency,
        "t_tol_ms": t_tol,
        "answered": answered,
        "max_overrun_ms": round(float(ov.max()), 2),
        "p99_overrun_ms": round(float(np.percentile(ov, 99)), 2),
        "public_labels_when_fast": public_fast,
        "leaked_tasks": leaked_tasks,
        "detail": {
            "slow_requests_total": total,
            "fast_requests_total": fast_total,
            "leaked_connections": leaked_conns,
            "sim_handlers_in_flight_after": sim_in_flight,
            "services": kinds,
            "dispatcher": args.dispatcher,
            "rows": [
                dict(
                    zip(
                        (
                            "service",
                            "latency",
                            "n",
                            "ok",
                            "max_overrun_ms",
                            "p99_overrun_ms",
                            "tasks_left",
                            "conns_left",
                            "sim_in_flight",
                            "loop_lag_max_ms",
                        ),
                        r,
                        strict=True,
                    )
                )
                for r in rows
            ],
            "note": "2 shared cores, simulator in its own process; overrun = elapsed - t_tol",
        },
    }


class HourlyMean:
    """The paper's estimator: t_est = mean of the hour's measured latencies (no tail, no decay)."""

    def __init__(self, cold_ms: float) -> None:
        self.cold = cold_ms
        self.sum = np.zeros(24)
        self.n = np.zeros(24)

    def record(self, ms: float, hour: int) -> None:
        self.sum[hour] += ms
        self.n[hour] += 1

    def t_est(self, hour: int) -> float:
        return float(self.sum[hour] / self.n[hour]) if self.n[hour] >= 5 else self.cold


def t_est_replay(args: argparse.Namespace) -> dict[str, object]:
    """Replay a recorded week of latencies with hour-of-day drift and a one-day degradation.

    Probes (the paper's 20 an hour, 60 s timeout) and the gate's own requests (t_tol uniform in
    [t_tol_min, t_tol_max] s, censored at t_tol) feed each estimator; we count how many asked
    requests came back in time.
    """
    from edge_server.cloud.config import LatencyConfig
    from edge_server.cloud.latency import LatencyEstimator
    from edge_server.cloud.simulator.model import LatencyModel

    rng = np.random.default_rng(args.seed)
    base = LatencyModel()
    worse = LatencyModel(mean_s=base.mean_s * 1.6, tail_prob=0.15)
    day0 = 1767571200.0  # 2026-01-05 00:00 UTC
    days = 7
    events: list[tuple[float, str]] = []
    for h in range(24 * days):
        for _ in range(20):
            events.append((day0 + h * 3600 + float(rng.uniform(0, 3600)), "probe"))
        for _ in range(int(rng.poisson(args.requests_per_hour))):
            events.append((day0 + h * 3600 + float(rng.uniform(0, 3600)), "request"))
    events.sort()
    series = []
    for t, kind in events:
        hour = (t - day0) / 3600 % 24
        model = worse if 4 <= (t - day0) / 86400 < 5 else base  # day 4: the service degrades
        lat = float(model.sample(rng, hour)[0]) * 1000.0
        t_tol = float(rng.uniform(args.t_tol_min_s, args.t_tol_max_s)) * 1000.0
        series.append((t, kind, lat, t_tol))
    results = []
    configs = [
        ("paper: hourly mean", None),
        ("p90, no recency", LatencyConfig(quantile=0.9, half_life_s=1e12, utc=True)),
        ("p90, half-life 1 day", LatencyConfig(quantile=0.9, half_life_s=86400.0, utc=True)),
        ("p95, half-life 1 day", LatencyConfig(quantile=0.95, half_life_s=86400.0, utc=True)),
        ("p50, half-life 1 day", LatencyConfig(quantile=0.5, half_life_s=86400.0, utc=True)),
    ]
    for name, cfg in configs:
        mean = HourlyMean(12_810.0)
        est = LatencyEstimator(cfg, clock=lambda: 0.0) if cfg else None
        asked = in_time = requests = 0
        marg = [0, 0]  # asked with t_tol <= 1.25 t_est: (asked, in time) — the quantile's edge
        degr = [0, 0]  # asked on the degraded day
        for t, kind, lat, t_tol in series:
            hour = int((t - day0) / 3600 % 24)
            if kind == "probe":
                if est:
                    est.record(min(lat, 60_000.0), censored=lat > 60_000.0, at=t)
                else:
                    mean.record(min(lat, 60_000.0), hour)
                continue
            requests += 1
            t_est = est.estimate(t).t_est_ms if est else mean.t_est(hour)
            if t_tol >= t_est:
                asked += 1
                in_time += lat <= t_tol
                if t_tol <= 1.25 * t_est:
                    marg[0] += 1
                    marg[1] += lat <= t_tol
                if 4 <= (t - day0) / 86400 < 5:
                    degr[0] += 1
                    degr[1] += lat <= t_tol
                if est:
                    est.record(min(lat, t_tol), censored=lat > t_tol, at=t)
                else:
                    mean.record(lat, hour) if lat <= t_tol else None
        results.append(
            {
                "estimator": name,
                "requests": requests,
                "asked": asked,
                "in_time": in_time,
                "in_time_rate": round(in_time / max(asked, 1), 4),
                "marginal_asked": marg[0],
                "marginal_in_time_rate": round(marg[1] / max(marg[0], 1), 4),
                "degraded_day_asked": degr[0],
                "degraded_day_in_time_rate": round(degr[1] / max(degr[0], 1), 4),
            }
        )
    return {
        "days": days,
        "probes_per_hour": 20,
        "requests_per_hour": args.requests_per_hour,
        "t_tol_s": [args.t_tol_min_s, args.t_tol_max_s],
        "target_in_time_rate": 0.9,
        "degraded_day": 4,
        "results": results,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--t-est",
        action="store_true",
        help="instead: replay a recorded latency week through the t_est estimators",
    )
    ap.add_argument("--requests-per-hour", type=float, default=30.0)
    ap.add_argument("--t-tol-min-s", type=float, default=5.0)
    ap.add_argument("--t-tol-max-s", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--requests", type=int, default=1000)
    ap.add_argument("--fast-requests", type=int, default=200)
    ap.add_argument("--concurrency", type=int, default=100)
    ap.add_argument("--t-tol-ms", type=float, default=1000.0)
    ap.add_argument(
        "--dispatcher",
        choices=["thread", "process", "loop"],
        default="process",
        help="where requests run: a child process (default, as the daemon), an I/O thread, "
        "the answering loop",
    )
    ap.add_argument(
        "--load",
        type=int,
        default=0,
        help="CPU hogs (busy-loop processes) running during the bench, to measure the "
        "deadline on a loaded machine",
    )
    ap.add_argument(
        "--load-nice",
        type=int,
        default=0,
        help="nice value of the hogs (0: foreign load; the daemon's own recognition workers "
        "run at work.worker_nice = 10)",
    )
    ap.add_argument(
        "--nice",
        type=int,
        default=0,
        help="nice value of the answering process (deploy/robocloud-edge.service: Nice=-5; "
        "negative values need root or CAP_SYS_NICE)",
    )
    ap.add_argument("--service", choices=["google", "cloudsight", "both"], default="both")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.t_est:
        res = t_est_replay(args)
        if args.json:
            print(json.dumps(res))
        else:
            for r in res["results"]:  # type: ignore[attr-defined]
                print(
                    f"{r['estimator']:24s} asked {r['asked']:5d}/{r['requests']:5d}  "
                    f"in time {r['in_time_rate']:.3f}   at the edge (t_tol<=1.25 t_est) "
                    f"{r['marginal_in_time_rate']:.3f} of {r['marginal_asked']:4d}   "
                    f"degraded day {r['degraded_day_in_time_rate']:.3f} of "
                    f"{r['degraded_day_asked']:4d}"
                )
        return 0
    if args.nice:
        os.setpriority(os.PRIO_PROCESS, 0, args.nice)
    hogs = [
        subprocess.Popen(
            [sys.executable, "-c", "while True: pass"], preexec_fn=_priority(args.load_nice)
        )
        for _ in range(args.load)
    ]
    try:
        out = asyncio.run(bench(args))
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    out["load_hogs"] = args.load
    out["load_nice"] = args.load_nice
    out["nice"] = args.nice
    out["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"{'service':11s} {'latency':12s} {'n':>5s} {'ok':>5s} {'max_ov':>8s} {'p99_ov':>8s} "
        f"{'tasks':>5s} {'conns':>5s} {'sim':>4s} {'lag':>6s}"
    )
    for r in out["detail"]["rows"]:  # type: ignore[index]
        print(
            f"{r['service']:11s} {r['latency']:12s} {r['n']:5d} {r['ok']:5d} "
            f"{r['max_overrun_ms']:8.1f} {r['p99_overrun_ms']:8.1f} {r['tasks_left']:5d} "
            f"{r['conns_left']:5d} {r['sim_in_flight']:4d} {r['loop_lag_max_ms']:6.1f}"
        )
    summary = {k: v for k, v in out.items() if k != "detail"}
    print(json.dumps(summary))
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
