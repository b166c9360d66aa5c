"""What Ray costs on one machine, against the process pool (issue 20; docs/scale.md).

    nice -n 10 .venv/bin/python bench/ray_overhead.py [--runs 5] [--meshes 4] [--json]

Needs root (it starts the tests' local cluster: two Ray nodes of one CPU each inside a private,
loopback-only network namespace, tests/edge_server/ray_support.py) and runs itself again inside
that namespace as the Ray driver. Per run, in the same run for both backends:

- `task`: the round trip of an empty call, one at a time (200 calls): a Ray task
  (`ray.get(f.remote())`), a Ray actor method, and `ProcessPoolExecutor.submit().result()`.
- `recognise`: `worker.recognise` (decode + ESF + voter of the shipped model) on 12 encoded views,
  one call at a time, through a `RayPool` of 2 actors and a `SwappablePool` of 2 processes: the
  median per call; the difference is Ray's overhead per recognition call.
- `transport`: the same round trip with a call that does no work but takes an encoded view and
  returns a full 4096-point `ViewOutcome` (what crosses per recognition call), 120 calls per run:
  the part of the overhead that load on the machine does not blur.
- `mesh` (skipped with `--meshes 0`): training views of `--meshes` training meshes (80 views
  each, the real plan's first meshes) built by the local spawn pool of 2 processes and by Ray
  tasks on the 2 nodes, warm (a first mesh per worker is run before timing): wall seconds per
  mesh, and the CPU seconds the worker process spent on one mesh (median; `process_time`, so
  the other work on the machine does not inflate it). The 10 000-mesh estimate uses the latter.

Two CPUs are shared with other work: the load average is reported; spreads are over `--runs`.
`--json` prints {"rows": [...], "runs": n, "loadavg": [...], "estimate": {...}}.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MESH_VIEWS = 80


def _noop() -> int:
    return 0


def _spread(xs: list[float]) -> dict[str, float]:
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def _round_trips(call: Any, n: int = 200) -> float:
    """Median µs of `call()` over n calls, one at a time."""
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        call()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e6


def _outcome_like(cloud: bytes, view_index: int) -> Any:
    """What `worker.recognise` hands back for a 4096-point view, without the work: the
    transport of one recognition call (the encoded view in, a full ViewOutcome out)."""
    import numpy as np

    from edge_server.daemon.worker import KEEP_POINTS, ViewOutcome
    from edge_server.recognition import ViewAnswer

    answer = ViewAnswer("mug", 1.0, tuple(range(12)), 3.0, KEEP_POINTS, view_index,
                        {"esf": 1.0, "voter": 1.0})  # fmt: skip
    pts = np.zeros((KEEP_POINTS, 3))
    return ViewOutcome(answer, "", "", (0.0, 0.0, 1.5), KEEP_POINTS, 1.0, 2.0, pts)


def _transport_us(pool: Any, views: list[bytes], rounds: int = 10) -> float:
    ts = []
    for _ in range(rounds):
        for i, c in enumerate(views):
            t = time.perf_counter()
            pool.submit(_outcome_like, c, i % 4).result(timeout=300)
            ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e6


def _per_call_ms(pool: Any, views: list[bytes]) -> float:
    from edge_server.daemon import worker

    ts = []
    for i, c in enumerate(views):
        t = time.perf_counter()
        pool.submit(worker.recognise, c, i % 4).result(timeout=300)
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1000.0


def _mesh_jobs(n: int) -> list[Any]:
    from edge_server.training import dataset

    return [j for j in dataset.plan(MESH_VIEWS) if j.split == "train"][:n]


def _cpu_job(job: Any) -> float:
    """One mesh as the data set builds it; returns the CPU seconds this process spent on it."""
    from edge_server.training.ray_jobs import _job

    t = time.process_time()
    _job(job)
    return time.process_time() - t


def _local_meshes(jobs: list[Any], warm: list[Any]) -> tuple[float, list[float]]:
    import multiprocessing as mp

    from edge_server.training import dataset

    with mp.get_context("spawn").Pool(2, initializer=dataset._worker_init) as pool:
        pool.map(_cpu_job, warm, chunksize=1)  # one warm-up mesh per worker
        t = time.perf_counter()
        cpu = pool.map(_cpu_job, jobs, chunksize=1)
        return time.perf_counter() - t, cpu


def _ray_meshes(ray: Any, jobs: list[Any], warm: list[Any]) -> tuple[float, list[float]]:
    task = ray.remote(num_cpus=1)(_cpu_job)
    ray.get([task.remote(j) for j in warm])
    t = time.perf_counter()
    cpu = ray.get([task.remote(j) for j in jobs])
    return time.perf_counter() - t, cpu


def inside(address: str, runs: int, meshes: int) -> dict[str, Any]:
    """The driver's side (inside the cluster's namespace)."""
    import ray

    from edge_server.daemon.config import WorkConfig
    from edge_server.daemon.pool import SwappablePool
    from edge_server.daemon.ray_pool import RayPool, connect
    from tests.edge_server.ray_cases import SHIPPED, clouds

    connect(address)
    views = clouds()[:12]
    jobs = _mesh_jobs(meshes + 2) if meshes else []
    warm, jobs = jobs[:2], jobs[2:]

    # no CPU reserved: the two recognition actors hold both CPUs meanwhile
    @ray.remote(num_cpus=0)
    def empty() -> int:
        return 0

    @ray.remote(num_cpus=0)
    class Echo:
        def ping(self) -> int:
            return 0

    echo = Echo.remote()  # type: ignore[attr-defined]
    ray.get(echo.ping.remote())
    ray.get(empty.remote())
    work = WorkConfig(model_dir=str(SHIPPED), workers=2, worker_nice=0)
    rpool = RayPool(WorkConfig(**{**work.__dict__, "backend": "ray", "ray_address": address}))
    ppool = SwappablePool(work)
    _per_call_ms(rpool, views[:4])  # warm: models loaded, ESF compiled in every worker
    _per_call_ms(ppool, views[:4])
    rows: dict[str, list[float]] = {}
    with ProcessPoolExecutor(1) as ex:
        ex.submit(_noop).result()
        for _ in range(runs):
            for name, call in (
                ("task_us_ray_task", lambda: ray.get(empty.remote())),
                ("task_us_ray_actor", lambda: ray.get(echo.ping.remote())),
                ("task_us_process_pool", lambda: ex.submit(_noop).result()),
            ):
                rows.setdefault(name, []).append(_round_trips(call))
            rows.setdefault("recognise_ms_ray", []).append(_per_call_ms(rpool, views))
            rows.setdefault("recognise_ms_process_pool", []).append(_per_call_ms(ppool, views))
            rows.setdefault("transport_us_ray", []).append(_transport_us(rpool, views))
            rows.setdefault("transport_us_process_pool", []).append(_transport_us(ppool, views))
    rpool.shutdown()
    ppool.shutdown()
    for _ in range(runs if meshes else 0):
        for name, (wall, cpu) in (
            ("ray", _ray_meshes(ray, jobs, warm)),
            ("process_pool", _local_meshes(jobs, warm)),
        ):
            rows.setdefault(f"mesh_wall_s_{name}", []).append(wall / len(jobs))
            rows.setdefault(f"mesh_cpu_s_{name}", []).append(statistics.median(cpu))
    pairs = zip(rows["recognise_ms_ray"], rows["recognise_ms_process_pool"], strict=True)
    rows["recognise_overhead_ms_ray"] = [a - b for a, b in pairs]
    pairs = zip(rows["transport_us_ray"], rows["transport_us_process_pool"], strict=True)
    rows["transport_overhead_us_ray"] = [a - b for a, b in pairs]
    return {"rows": [{"what": k, **_spread(v), "values": v} for k, v in rows.items()]}


def _estimate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    by = {r["what"]: r for r in rows}
    if "mesh_cpu_s_ray" not in by:
        return {"basis": "not run (--meshes 0)"}
    cpu_s = by["mesh_cpu_s_ray"]["median"]  # CPU seconds of one 80-view mesh in a Ray task
    out = {
        "basis": (
            "the median CPU seconds of one 80-view training mesh inside a Ray task (render + "
            "segmentation + ESF; process_time in the task, so other work on this loaded machine "
            "does not count), times 10 000 meshes, spread evenly over N nodes of 2 cores like "
            "this machine's, each core running one task at a time at full speed; plus the "
            "driver's round trip per task; no node failures, no stragglers. An estimate, not "
            "a measurement"
        ),
        "cpu_s_per_mesh": cpu_s,
        "hours": {},
    }
    per_task_s = by["task_us_ray_task"]["median"] / 1e6
    for n in (1, 2, 4, 8, 16):
        total = 10_000 * cpu_s / (2 * n) + 10_000 * per_task_s
        out["hours"][str(n)] = round(total / 3600.0, 2)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--meshes", type=int, default=4)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--inside", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inside:
        print(json.dumps(inside(args.inside, args.runs, args.meshes)))
        return 0
    from tests.edge_server.ray_support import env, local_cluster, why_not

    why = why_not()
    if why:
        print(f"bench/ray_overhead.py: {why}", file=sys.stderr)
        return 2
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="rc-ray-") as tmp, local_cluster(Path(tmp)) as c:
        res = subprocess.run(
            [*c.prefix(), sys.executable, str(Path(__file__).resolve()), "--inside", c.address,
             "--runs", str(args.runs), "--meshes", str(args.meshes)],
            env=env(), capture_output=True, text=True, cwd=ROOT,
        )  # fmt: skip
    if res.returncode != 0:
        print(res.stdout, res.stderr, file=sys.stderr)
        return 1
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out.update(runs=args.runs, meshes=args.meshes, loadavg=[load0, os.getloadavg()])
    out["estimate"] = _estimate(out["rows"])
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for r in out["rows"]:
            print(f"{r['what']:28s} median {r['median']:10.3f}  [{r['min']:.3f} .. {r['max']:.3f}]")
        print("10 000 meshes, hours on N nodes (estimate):", out["estimate"]["hours"])
        print("load average before/after:", out["loadavg"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
