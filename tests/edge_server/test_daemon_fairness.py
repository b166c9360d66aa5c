"""Fairness of the edge's work queue: one robot flooding views cannot starve the others.

Pure checks of the per-robot quotas and the round-robin order, then the daemon over real LCM
(tcpq through the hub, a real worker process): a flooder's views get BUSY, the other robot's
views are all accepted and its object is answered while the flood is still being worked off."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from edge_server.daemon.fairqueue import FairQueue
from edge_server.daemon.requests import Ack, RequestTable
from edge_server.training.primitives import primitive_views
from lcmtypes import channels
from lcmtypes import robocloud as rc
from tests.edge_server.daemon_support import build_model, edge_config, running, view_msg
from tests.edge_server.test_daemon_service import Robot, _sim


def test_quota_refuses_the_flooder_and_round_robin_serves_everyone() -> None:
    q: FairQueue[str] = FairQueue(total=4, per_robot=3)
    assert [q.offer("flood", f"f{i}") for i in range(3)] == [None] * 3
    assert q.offer("flood", "f3") is not None and "quota" in str(q.offer("flood", "f3"))
    assert q.offer("a", "a0") is None  # the queue is now full (4) ...
    assert "full" in str(q.offer("a", "a1"))  # ... for a robot that has a view waiting
    assert q.offer("b", "b0") is None  # a robot with nothing queued always gets one place
    assert q.qsize() == 5 and q.full()
    order = [q.get_nowait() for _ in range(5)]
    assert order == ["f0", "a0", "b0", "f1", "f2"]  # one view of each robot in turn
    with pytest.raises(asyncio.QueueEmpty):
        q.get_nowait()
    assert q.qsize() == 0 and q.robots() == 0


def test_open_requests_quota_per_robot() -> None:
    t: RequestTable[int] = RequestTable(5.0, max_open=10, max_open_per_robot=2)
    assert t.admit("flood", "q0", 0, 1, 0.0)[0] is Ack.OK
    assert t.admit("flood", "q1", 0, 1, 0.0)[0] is Ack.OK
    ack, detail = t.admit("flood", "q2", 0, 1, 0.0)
    assert ack is Ack.BUSY and "robot quota" in detail
    assert t.admit("other", "q0", 0, 1, 0.0)[0] is Ack.OK
    t.answer("flood", "q0", 0, 1)
    assert [r.key for r in t.ready(0.1)] == [("flood", "q0")]
    assert t.admit("flood", "q2", 0, 1, 0.2)[0] is Ack.OK  # a place came free
    t.forget_view("flood", "q2", 0)  # a view answered BUSY by the queue frees it again
    assert t.open_by_robot == {"flood": 1, "other": 1}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_model(tmp_path_factory.mktemp("model"))


def test_flooding_robot_gets_busy_and_the_other_robot_is_answered(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    n_flood = 30

    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            cfg = edge_config(tmp_path, model_dir, hub_url, sim_url, queue_size=8,
                              robot_queue_size=4, robot_open_requests=64)  # fmt: skip
            async with running(cfg):
                flooder, victim = Robot(hub_url, "flood"), Robot(hub_url, "calm")
                flooder.bridge.start()
                victim.bridge.start()
                await asyncio.sleep(0.3)
                clouds = primitive_views("ball", n_flood, n_points=2000, seed=3)
                pending = {
                    f"f{i}": view_msg("flood", f"f{i}", 0, 1, p) for i, p in enumerate(clouds)
                }
                for m in pending.values():  # the flood arrives first and fills the queue
                    flooder.bus.publish(channels.RC_VIEW, m)
                await flooder.wait(lambda: len(flooder.acks) == n_flood)
                # then the calm robot's one object, its four views at once, sent once only
                for i, pts in enumerate(primitive_views("box", 4, n_points=600, seed=5)):
                    victim.bus.publish(channels.RC_VIEW, view_msg("calm", "c0", i, 4, pts))
                # the flooder re-sends what was BUSY, as an agent does, until all is accepted
                busy_seen, flood_done_at_calm = 0, None
                for _round in range(300):
                    busy = {
                        a.request_id for a in flooder.acks if a.status == rc.view_ack_t.STATUS_BUSY
                    }
                    accepted = {
                        a.request_id for a in flooder.acks if a.status == rc.view_ack_t.STATUS_OK
                    }
                    busy_seen = max(busy_seen, len(busy))
                    pending = {k: v for k, v in pending.items() if k not in accepted}
                    if victim.results and flood_done_at_calm is None:
                        flood_done_at_calm = len(flooder.results)
                    if not pending and victim.results:
                        break
                    for m in pending.values():
                        flooder.bus.publish(channels.RC_VIEW, m)
                    await asyncio.sleep(0.2)
                await victim.wait(lambda: len(victim.results) == 1, timeout=120)
                await flooder.wait(lambda: len(flooder.results) == n_flood, timeout=240)
                flooder.bridge.stop()
                victim.bridge.stop()
        # the calm robot: every view accepted at once, its object answered ...
        assert sorted(a.view_index for a in victim.acks) == [0, 1, 2, 3]
        assert {a.status for a in victim.acks} == {rc.view_ack_t.STATUS_OK}
        (res,) = victim.results
        assert res.request_id == "c0" and res.views_received == 4
        assert res.error_code == rc.result_t.ERROR_NONE
        # ... before the flood was worked off (it waited behind one view of the flooder's at a
        # time, not behind the whole flood)
        assert flood_done_at_calm is not None and flood_done_at_calm < n_flood // 2
        # the flooder got the BUSY acks, and yet every one of its requests was answered once
        assert busy_seen > 0
        assert sorted(r.request_id for r in flooder.results) == sorted(pending_ids(n_flood))
        assert victim.foreign == 0 and flooder.foreign == 0

    asyncio.run(scenario())


def pending_ids(n: int) -> list[str]:
    return [f"f{i}" for i in range(n)]
