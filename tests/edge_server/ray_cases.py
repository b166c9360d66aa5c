"""The Ray backend and Ray training on a real two-node cluster (issue #20).

Not collected by itself (the name does not match test_*.py): tests/edge_server/test_ray_cluster.py
starts a local cluster inside a private network namespace and runs this file there with pytest,
RC_RAY_ADDRESS naming the cluster. Everything is real: Ray actors on two raylets, real process
pools to compare with, LCM through the project's hub on the namespace's loopback, SQLite.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import signal
import subprocess
from concurrent.futures import Future
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from edge_server.daemon import worker
from edge_server.daemon.config import WorkConfig
from edge_server.daemon.pool import SwappablePool, make_pool
from edge_server.daemon.ray_pool import RayPool
from edge_server.errors import WorkerPoolError
from edge_server.recognition import Recognizer
from edge_server.training import dataset
from edge_server.training.primitives import KINDS, primitive_views
from lcmtypes import robocloud as rc
from lcmtypes.transport import Bus
from tests.edge_server.daemon_support import build_model, edge_config, view_msg
from tests.edge_server.fault_support import Robot, edge
from tests.edge_server.ray_support import REPO, is_loopback

ADDRESS = os.environ.get("RC_RAY_ADDRESS", "")
pytestmark = pytest.mark.skipif(
    not ADDRESS, reason="run in its cluster's namespace by tests/edge_server/test_ray_cluster.py"
)
SHIPPED = REPO / "models" / "recognition"
OK = rc.result_t.ERROR_NONE
NO_CLOUD = "http://127.0.0.1:9"


def clouds() -> list[bytes]:
    """Encoded views (the wire's codec) of five primitive kinds, three each."""
    out = []
    for k, kind in enumerate(KINDS[:5]):
        for j, pts in enumerate(primitive_views(kind, 3, n_points=600, seed=40 + k)):
            out.append(bytes(view_msg("r", f"{kind}{j}", 0, 1, pts).cloud))
    return out


def run_all(pool: Any, views: list[bytes]) -> list[worker.ViewOutcome]:
    futures: list[Future[worker.ViewOutcome]] = [
        pool.submit(worker.recognise, c, i % 4) for i, c in enumerate(views)
    ]
    return [f.result(timeout=300) for f in futures]


def comparable(o: worker.ViewOutcome) -> dict[str, Any]:
    """An outcome without its timings (decode_ms, total_ms, the answer's per-stage ms)."""
    answer = asdict(o.answer) if o.answer is not None else None
    if answer is not None:
        answer.pop("ms")
        # NaN (e.g. no reference views in a small model) never equals itself: compare it by name
        answer = {k: "nan" if isinstance(v, float) and math.isnan(v) else v
                  for k, v in answer.items()}  # fmt: skip
    pts = None if o.points is None else o.points.tobytes()
    return {"answer": answer, "error": o.error, "detail": o.detail,
            "centroid": o.centroid_cam, "n_points": o.n_points, "points": pts}  # fmt: skip


def ray_work(model_dir: Path | str, **kw: Any) -> WorkConfig:
    base = WorkConfig(model_dir=str(model_dir), backend="ray", ray_address=ADDRESS, workers=2)
    return replace(base, worker_nice=0, **kw)


@pytest.fixture(scope="module")
def small_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_model(tmp_path_factory.mktemp("model"))


def test_actors_on_two_nodes_answer_like_the_process_pool_and_listen_on_loopback() -> None:
    views = clouds()
    local = SwappablePool(WorkConfig(model_dir=str(SHIPPED), workers=1, worker_nice=0))
    try:
        expected = [comparable(o) for o in run_all(local, views)]
    finally:
        local.shutdown()
    pool = make_pool(ray_work(SHIPPED))
    assert isinstance(pool, RayPool)
    try:
        got = [comparable(o) for o in run_all(pool, views)]
        assert len(set(pool._pool.nodes())) == 2  # type: ignore[union-attr]  # SPREAD: both nodes
        rows = listeners_here()
        # the actors' and this driver's own gRPC servers are there too (comm names: 15 chars)
        assert sum("ray::Recognitio" in p for _, p in rows) >= 2, rows
        assert any(f"pid={os.getpid()}," in p for _, p in rows), rows
        assert any("gcs_server" in p for _, p in rows) and sum("raylet" in p for _, p in rows) >= 2
        assert [a for a, _ in rows if not is_loopback(a)] == [], rows
    finally:
        pool.shutdown()
    assert all(e["answer"] is not None for e in expected)
    assert len({e["answer"]["label"] for e in expected}) >= 2  # not one label for everything
    assert got == expected


def listeners_here() -> list[tuple[str, str]]:
    out = subprocess.run(["ss", "-ltunpH"], capture_output=True, text=True, check=True).stdout
    return [(f[4], " ".join(f[6:])) for f in (ln.split() for ln in out.splitlines()) if len(f) > 4]


def test_a_killed_actor_is_rebuilt_and_every_request_answered_through_the_daemon(
    tmp_path: Path, small_model: Path, hub_url: str
) -> None:
    """The faults test of the process pool (test_daemon_faults.py), on actors: kill -9 of an
    actor mid-run; health says degraded/rebuilding; every request is answered once."""
    views = primitive_views("box", 6, n_points=600, seed=21)

    async def scenario() -> None:
        cfg = edge_config(tmp_path, small_model, hub_url, NO_CLOUD, backend="ray",
                          ray_address=ADDRESS, workers=2, worker_nice=0,
                          pool_rebuild_backoff_s=1.0)  # fmt: skip
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "rr")
            await asyncio.sleep(0.3)
            robot.send(view_msg("rr", "a0", 0, 1, views[0]))
            await robot.wait(lambda: len(robot.results) == 1, 180, "the first result")
            assert robot.results[0].error_code == OK, robot.results[0].detail
            old = e.pool.worker_pids()
            assert len(old) == 2
            # kill first, then send: on a quiet machine four small views were all answered
            # before a kill after their acks, so no task ever met the dead actor
            os.kill(old[0], signal.SIGKILL)
            for i in range(4):
                robot.send(view_msg("rr", f"b{i}", 0, 1, views[1 + i]))
            await robot.wait(lambda: len(robot.acks) >= 3, 60, "acks")
            await robot.wait(lambda: e.service.state() == "degraded", 60, "degraded")
            assert e.service.status()["workers"]["state"] == "rebuilding"
            await robot.wait(lambda: len(robot.results) == 5, 240, "every result")
            ids = sorted(r.request_id for r in robot.results)
            assert ids == ["a0", "b0", "b1", "b2", "b3"]
            assert [r.error_code for r in robot.results] == [OK] * 5
            assert e.service.state() == "ready" and e.pool.rebuilds == 1
            new = e.pool.worker_pids()
            assert len(new) == 2 and not set(new) & set(old)
            robot.bridge.stop()

    asyncio.run(scenario())


def test_a_swap_moves_later_tasks_to_new_actors_on_the_new_model(small_model: Path) -> None:
    views = clouds()[:6]
    pool = RayPool(ray_work(SHIPPED))
    try:
        first = run_all(pool, views)
        old = set(pool.worker_pids())
        asyncio.run(pool.swap(str(small_model)))
        assert pool.model_dir == str(small_model) and pool.swaps == 1
        after = run_all(pool, views)
        assert not set(pool.worker_pids()) & old  # new actors; the old ones were retired
    finally:
        pool.shutdown()
    rec = Recognizer.from_model_dir(small_model)  # what the new model answers, in this process
    worker._recognizer = rec
    try:
        direct = [comparable(worker.recognise(c, i % 4)) for i, c in enumerate(views)]
    finally:
        worker._recognizer = None
    assert [comparable(o) for o in after] == direct
    assert [o.answer.label for o in first] != [o.answer.label for o in after]  # type: ignore[union-attr]


def test_a_model_that_cannot_load_fails_the_pool_after_its_rebuilds(tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(SHIPPED, bad)
    for onnx in bad.glob("*.onnx"):
        onnx.write_bytes(b"not an onnx graph")
    pool = RayPool(ray_work(bad, max_pool_rebuilds=1, pool_rebuild_backoff_s=0.1))
    try:
        fut = pool.submit(worker.recognise, clouds()[0], 0)
        with pytest.raises(WorkerPoolError):
            fut.result(timeout=240)
        assert pool.state == "failed" and pool.breaks == 2 and pool.rebuilds == 1
    finally:
        pool.shutdown()


def test_ray_training_views_equal_the_local_pool_s(tmp_path: Path) -> None:
    """`robocloud train --ray`: the data set of a small plan (one training and one held-out
    mesh of each split's head, 4 views per training mesh) built as Ray tasks equals the one the
    local process pool builds: manifest (but for how and how fast it was built) and arrays."""
    local = dataset.build(tmp_path / "local", workers=2, views_per_mesh=4, limit=1)
    remote = dataset.build(tmp_path / "ray", views_per_mesh=4, limit=1, ray_address=ADDRESS)
    assert local["executor"] == "processes" and remote["executor"] == "ray"
    assert remote["workers"] == 2  # the cluster's CPUs
    how = ("seconds", "workers", "executor")
    on_disk = json.loads((tmp_path / "ray" / "manifest.json").read_text())
    assert {k: v for k, v in on_disk.items() if k not in how} == {
        k: v for k, v in json.loads((tmp_path / "local" / "manifest.json").read_text()).items()
        if k not in how
    }  # fmt: skip
    assert local["split"]["train"]["views"] > 0 and local["split"]["held_out"]["views"] > 0
    for name in ("train.npz", "eval.npz"):
        with np.load(tmp_path / "local" / name) as a, np.load(tmp_path / "ray" / name) as b:
            assert sorted(a.files) == sorted(b.files)
            for key in a.files:
                assert np.array_equal(a[key], b[key]), (name, key)
