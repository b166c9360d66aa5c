"""Faults of the edge daemon's own parts (issue #17): a recognition worker killed with kill -9,
a pool that cannot be rebuilt, a storage error while finishing, a failing publish, oversized and
corrupted views, an excessive t_tol_ms, and the interim answers of protocol revision 2.

All real: worker processes of a real `SwappablePool`, LCM through a loopback hub, SQLite files
that another connection locks, the public-cloud simulator over HTTP."""

from __future__ import annotations

import asyncio
import dataclasses
import os
import shutil
import signal
import socket
import sqlite3
from pathlib import Path
from typing import Any

import pytest

from edge_server.cloud.simulator.model import LatencyModel
from edge_server.training.primitives import KINDS, primitive_views
from lcmtypes import channels
from lcmtypes import robocloud as rc
from lcmtypes.codec.header import HEADER_BYTES
from lcmtypes.transport import Bus
from tests.conftest import free_port
from tests.edge_server.cloud_support import sim
from tests.edge_server.daemon_support import build_model, edge_config, skipped_view_msg, view_msg
from tests.edge_server.fault_support import Robot, copy_model, edge

OK = rc.result_t.ERROR_NONE
NO_CLOUD = "http://127.0.0.1:9"  # never asked: these edges run without a public cloud


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_model(tmp_path_factory.mktemp("model"))


BOXES = primitive_views("box", 12, n_points=600, seed=21)


def one_view(robot: str, request: str, k: int = 0, **kw: Any) -> Any:
    return view_msg(robot, request, 0, 1, BOXES[k % len(BOXES)], **kw)


def worker_pids() -> list[int]:
    """This process's live multiprocessing children (the recognition workers), from /proc."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and fields[0] != "Z" and b"spawn_main" in cmd:
            out.append(int(stat.parent.name))
    return sorted(out)


def by_request(results: list[Any]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for r in results:
        out.setdefault(r.request_id, []).append(r)
    return out


# ---- 1. a dead recognition worker ---------------------------------------------------------------
def test_a_killed_worker_is_rebuilt_and_health_says_degraded_meanwhile(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        cfg = edge_config(tmp_path, model_dir, hub_url, NO_CLOUD, pool_rebuild_backoff_s=1.5)
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "rw")
            await asyncio.sleep(0.3)
            robot.send(one_view("rw", "a0"))
            await robot.wait(lambda: len(robot.results) == 1, what="the first result")
            assert robot.results[0].error_code == OK
            (old_pid,) = worker_pids()
            # kill first, then send: a kill after the acks raced the views (on a quiet CI
            # machine all four could be answered before it, and 'degraded' never came)
            os.kill(old_pid, signal.SIGKILL)
            for i in range(4):
                robot.send(one_view("rw", f"b{i}", i))
            await robot.wait(lambda: len(robot.acks) >= 2, what="acks")
            await robot.wait(lambda: e.service.state() == "degraded", 20, "degraded")
            status = e.service.status()
            assert status["workers"]["state"] == "rebuilding"
            await robot.wait(lambda: len(robot.results) == 5, 90, "every result")
            got = by_request(robot.results)
            # every request answered exactly once, all recognised (in-flight ones re-submitted)
            assert sorted(got) == ["a0", "b0", "b1", "b2", "b3"]
            assert all(len(v) == 1 for v in got.values())
            assert [r.error_code for r in robot.results] == [OK] * 5, [
                r.detail for r in robot.results
            ]
            assert e.service.state() == "ready" and e.pool.rebuilds == 1
            assert e.pool.worker_pids() == worker_pids() and old_pid not in worker_pids()
            robot.send(one_view("rw", "c0"))
            await robot.wait(lambda: len(robot.results) == 6, what="after the rebuild")
            assert robot.results[-1].error_code == OK
            robot.bridge.stop()

    asyncio.run(scenario())


def test_a_pool_that_cannot_be_rebuilt_fails_requests_and_stops_the_watchdog(
    tmp_path: Path, model_dir: Path, hub_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.setblocking(False)
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))

    def watchdog_pings() -> int:
        n = 0
        while True:
            try:
                n += notify.recv(64) == b"WATCHDOG=1"
            except BlockingIOError:
                return n

    async def scenario() -> None:
        model = copy_model(model_dir, tmp_path / "model")
        cfg = edge_config(tmp_path, model, hub_url, NO_CLOUD, max_pool_rebuilds=1,
                          pool_rebuild_backoff_s=0.1, heartbeat_s=0.1)  # fmt: skip
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "rf")
            await asyncio.sleep(0.3)
            robot.send(one_view("rf", "a0"))
            await robot.wait(lambda: len(robot.results) == 1, what="the first result")
            assert robot.results[0].error_code == OK and watchdog_pings() > 0
            shutil.rmtree(model)  # every new worker now fails to load its model
            (pid,) = worker_pids()
            os.kill(pid, signal.SIGKILL)
            robot.send(one_view("rf", "x0"))
            await robot.wait(lambda: len(robot.results) == 2, 60, "the failed request's result")
            res = robot.results[1]
            assert res.request_id == "x0" and res.error_code == rc.result_t.ERROR_UNAVAILABLE
            assert "unavailable" in res.detail or "died" in res.detail, res.detail
            assert e.service.state() == "failed" and e.pool.state == "failed"
            watchdog_pings()
            await asyncio.sleep(0.5)  # five heartbeats
            assert watchdog_pings() == 0  # systemd's watchdog is no longer fed: it restarts us
            robot.send(one_view("rf", "y0"))  # later requests fail at once, never hang
            await robot.wait(lambda: len(robot.results) == 3, 10, "a later result")
            assert robot.results[2].error_code == rc.result_t.ERROR_UNAVAILABLE
            robot.bridge.stop()

    try:
        asyncio.run(scenario())
    finally:
        notify.close()


# ---- 2. exactly one result per request ----------------------------------------------------------
def test_a_locked_latency_store_does_not_cost_the_answer(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        async with sim(latency=LatencyModel(fixed_s=0.05)) as (_app, url):
            cfg = edge_config(tmp_path, model_dir, hub_url, url)
            lat = dataclasses.replace(cfg.cloud.latency, db_path=str(tmp_path / "lat.sqlite"))
            cfg = dataclasses.replace(cfg, cloud=dataclasses.replace(cfg.cloud, latency=lat))
            async with edge(cfg, with_cloud=True) as e:
                robot = Robot(Bus(hub_url), "rl")
                await asyncio.sleep(0.3)
                lock = sqlite3.connect(lat.db_path, isolation_level=None)
                lock.execute("BEGIN EXCLUSIVE")  # another process holds the latency store
                try:
                    torus = primitive_views(KINDS[4], 1, n_points=600, seed=3)[0]  # "other"
                    robot.send(view_msg("rl", "t0", 0, 1, torus))
                    await robot.wait(lambda: len(robot.results) == 1, 30, "the result")
                finally:
                    lock.execute("ROLLBACK")
                    lock.close()
                res = robot.results[0]
                assert res.error_code == OK, res.detail
                assert res.source == rc.result_t.SOURCE_PUBLIC  # the public cloud was asked
                assert e.phase is not None
                assert getattr(e.phase.estimator, "store_errors", 0) >= 1
                robot.bridge.stop()

    asyncio.run(scenario())


def test_a_failed_map_write_is_reported_in_the_result(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        cfg = edge_config(tmp_path, model_dir, hub_url, NO_CLOUD)
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "rm")
            await asyncio.sleep(0.3)
            robot.send(one_view("rm", "m0"))
            await robot.wait(lambda: len(robot.results) == 1, what="the stored result")
            assert robot.results[0].map_status == rc.result_t.MAP_STORED
            e.map.close()  # the map store is gone (closed database, stopped writer)
            robot.send(one_view("rm", "m1", 1))
            await robot.wait(lambda: len(robot.results) == 2, 30, "the unstored result")
            res = robot.results[1]
            assert res.error_code == OK and res.label != "unknown"
            assert res.map_status == rc.result_t.MAP_FAILED
            assert "map: not stored" in res.detail
            assert e.service.counters["map_errors"] == 1
            robot.bridge.stop()

    asyncio.run(scenario())


def test_a_view_re_sent_after_the_answer_gets_the_same_result_again(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    """A result lost on the way back (udpm loss; found by bench/faults.py) is recovered: the
    robot's result poll re-sends a view, the edge answers DUPLICATE and re-publishes the result
    (the same message: same header), and a new request is still answered once."""

    async def scenario() -> None:
        cfg = edge_config(tmp_path, model_dir, hub_url, NO_CLOUD)
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "rq")
            await asyncio.sleep(0.3)
            robot.send(one_view("rq", "q0"))
            await robot.wait(lambda: len(robot.results) == 1, what="the result")
            poll = skipped_view_msg("rq", "q0", 0, 1, "result poll")
            poll.attempt = 1
            robot.send(poll)  # the poll of a robot that lost the result (a skipped placeholder)
            await robot.wait(lambda: len(robot.acks) == 2, what="the poll's ack")
            assert robot.acks[1].status == rc.view_ack_t.STATUS_DUPLICATE
            await robot.wait(lambda: len(robot.results) == 2, 10, "the result, again")
            first, again = robot.results
            assert (again.request_id, again.label) == (first.request_id, first.label)
            assert (again.header.seq, again.header.utime) == (first.header.seq, first.header.utime)
            assert e.service.counters["results"] == 1  # answered once, re-sent once
            assert e.service.counters["results_republished"] == 1
            robot.bridge.stop()

    asyncio.run(scenario())


def test_a_result_whose_publish_fails_is_published_when_the_link_is_back(
    tmp_path: Path, model_dir: Path
) -> None:
    from lcmtypes.transport import ensure_hub

    url = f"tcpq://127.0.0.1:{free_port()}"
    hub = ensure_hub(url)
    assert hub is not None

    async def scenario() -> None:
        nonlocal hub
        cfg = edge_config(tmp_path, model_dir, url, NO_CLOUD, view_timeout_s=1.0)
        async with edge(cfg) as e:
            robot = Robot(Bus(url), "rp")
            await asyncio.sleep(0.3)
            robot.send(view_msg("rp", "p0", 0, 2, BOXES[0]))  # one of two views: waits 1 s
            await robot.wait(lambda: len(robot.acks) == 1, what="the ack")
            robot.bridge.stop()
            assert hub is not None
            hub.stop()  # the link goes down before the result is due
            await robot.wait(
                lambda: e.service.counters["result_publish_errors"] >= 1, 20, "a failed publish"
            )
            assert e.service.counters["results"] == 0  # not published, and the task lives on
            hub = ensure_hub(url)
            # the retry publishes it once the hub is back (LCM's tcpq client reconnects on
            # publish). Asserted on the edge's side: a robot connecting to the new hub now races
            # that retry, and lcm's tcpq client does not resubscribe after its hub died.
            await robot.wait(lambda: e.service.counters["results"] == 1, 30, "the re-tried result")
            assert e.service.counters["results_unsent"] == 0
            assert e.bus.published[channels.for_robot(channels.RC_RESULT, "rp")] == 1
            # and the edge receives again (its bridge re-attached to the reconnected socket): a
            # robot on the new hub gets its next request answered end to end
            again = Robot(Bus(url), "rp")
            await asyncio.sleep(0.3)
            for _ in range(100):  # re-send until acknowledged, as the agent does
                again.send(one_view("rp", "p1", 1))
                await asyncio.sleep(0.3)
                if again.acks:
                    break
            await again.wait(lambda: len(again.results) == 1, 30, "a result after the restart")
            assert again.results[0].request_id == "p1" and again.results[0].error_code == OK
            again.bridge.stop()

    try:
        asyncio.run(scenario())
    finally:
        if hub is not None:
            hub.stop()


# ---- 3. oversized and corrupted views; 4. the t_tol cap ---------------------------------------
def test_oversized_views_are_refused_on_arrival_and_t_tol_is_capped(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        cfg = edge_config(tmp_path, model_dir, hub_url, NO_CLOUD, max_view_bytes=256 * 1024,
                          max_t_tol_ms=3000)  # fmt: skip
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "ro")
            await asyncio.sleep(0.3)
            big = one_view("ro", "big")
            big.crop = big.crop + b"\0" * (300 * 1024)  # a valid cloud, a 300 KiB crop
            big.crop_size = len(big.crop)
            robot.send(big)
            await robot.wait(lambda: len(robot.acks) == 1, what="the refusal")
            ack = robot.acks[0]
            assert ack.status == rc.view_ack_t.STATUS_BAD_PAYLOAD and "too large" in ack.detail
            assert e.service.queue.qsize() == 0 and not e.service.table.open  # not queued
            assert e.service.counters["views_too_large"] == 1
            # a request asking the edge to wait 1e9 ms for the public cloud gets the cap
            meta = e.service._meta(one_view("ro", "t", t_tol_ms=1_000_000_000), "ro", 0.0)
            assert meta.t_tol_ms == 3000.0 and e.service.counters["t_tol_capped"] == 1
            assert e.service._meta(one_view("ro", "t", t_tol_ms=500), "ro", 0.0).t_tol_ms == 500
            robot.bridge.stop()

    asyncio.run(scenario())


def test_the_loop_does_not_read_a_view_body_the_worker_checks_its_crc(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    """Functional proof that the checksum is off the event loop: a view whose body is corrupted
    (CRC mismatch) is acknowledged OK on arrival — the loop only parsed the header — and the
    worker's decode reports the bad checksum in the result."""

    async def scenario() -> None:
        cfg = edge_config(tmp_path, model_dir, hub_url, NO_CLOUD)
        async with edge(cfg) as e:
            robot = Robot(Bus(hub_url), "rc")
            await asyncio.sleep(0.3)
            v = one_view("rc", "crc")
            body = bytearray(v.cloud)
            body[HEADER_BYTES + 5] ^= 0xFF  # one flipped byte in the geometry stream
            v.cloud = bytes(body)
            robot.send(v)
            await robot.wait(lambda: len(robot.results) == 1, what="the result")
            assert robot.acks[0].status == rc.view_ack_t.STATUS_OK
            res = robot.results[0]
            assert res.error_code == rc.result_t.ERROR_BAD_PAYLOAD and "checksum" in res.detail
            del e
            robot.bridge.stop()

    asyncio.run(scenario())


# ---- 7b. interim answers (protocol rev. 2, issue #18) --------------------------------------------
def test_interim_answers_after_each_view_but_the_last(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        # a long view timeout: the first view also waits for the fresh worker to load its model
        cfg = edge_config(tmp_path, model_dir, hub_url, NO_CLOUD, view_timeout_s=60.0)
        async with edge(cfg):
            robot = Robot(Bus(hub_url), "ri")
            await asyncio.sleep(0.3)
            views = primitive_views("box", 4, n_points=600, seed=5)
            for i, pts in enumerate(views):
                robot.send(view_msg("ri", "q", i, 4, pts))
                await robot.wait(lambda i=i: len(robot.interims) == i + 1 or robot.results,
                                 what="an interim answer")  # fmt: skip
            await robot.wait(lambda: len(robot.results) == 1, what="the result")
            res = robot.results[0]
            assert [m.view_index for m in robot.interims] == [0, 1, 2]
            assert [m.views_answered for m in robot.interims] == [1, 2, 3]
            assert all(m.views_expected == 4 and m.request_id == "q" for m in robot.interims)
            last = robot.interims[-1]
            assert last.label == res.mission_label or res.winning_view == 3
            for m in robot.interims:
                assert m.label in ("box", *KINDS, "other") and 0.0 <= m.confidence <= 1.0
                # no public cloud: doubtful only for "other"; enough needs a confident label
                assert m.doubtful == (m.label == "other")
                if m.enough:
                    assert not m.doubtful and m.confidence >= 0.5
            # with min_view_agreement 0.5, one view of four can never be enough
            assert not robot.interims[0].enough
            robot.bridge.stop()

    asyncio.run(scenario())
