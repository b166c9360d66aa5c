"""The LCM link on a real memq:// bus against the stand-in edge: acks, bounded re-sends, results."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest

from agent.config import LinkConfig, PerceptionConfig
from agent.link import ACKED, BAD_PAYLOAD, DUPLICATE, NO_ACK, EdgeLink
from agent.messages import Stamper, view_msg
from agent.perception import segment
from firmware_bridge.camera.base import Mount
from lcmtypes import channels
from lcmtypes.codec import encode
from lcmtypes.robocloud import header_t, view_ack_t, view_t
from lcmtypes.transport import Bus
from tests.agent.receiver import Pump, StandInEdge
from tests.agent.synth import render, tabletop_scene

FAST = LinkConfig(ack_timeout_s=0.05, max_resends=2, busy_backoff_s=0.01, result_timeout_s=0.3)
ACK_R0 = channels.for_robot(channels.RC_VIEW_ACK, "r0")  # robot r0's own channels
RESULT_R0 = channels.for_robot(channels.RC_RESULT, "r0")
_ids = itertools.count()


@pytest.fixture
def bus() -> Any:
    b = Bus("memq://")
    yield b
    b.close()


def _view(index: int = 0, count: int = 1, object_id: int = 1) -> view_t:
    frame, _ = render(tabletop_scene(), mount=Mount(1.1, math.radians(30)))
    obj = segment(frame, PerceptionConfig()).objects[0]
    return view_msg(
        header_t(),
        request_id=f"r{next(_ids)}",
        object_id=object_id,
        view_index=index,
        view_count=count,
        view_angle=0.0,
        pose=(0.0, 0.0, 0.0),
        frame=frame,
        cluster=obj,
        object_xyz=(1.0, 0.0, 0.1),
        t_tol_ms=100,
        cloud=encode(obj.points_cam, obj.colors, resolution=0.002),
        crop_pad_px=4,
        with_crop=True,
    )


def test_view_acked_and_result_received(bus: Bus) -> None:
    edge = StandInEdge(bus)
    link = EdgeLink(bus, Stamper("r0"), FAST)
    msg = _view()
    out = link.send_view(msg)
    assert (out.status, out.sends) == (ACKED, 1)
    got = edge.views[0]
    assert got.n_decoded == msg.n_points and got.crop_shape[2] == 3
    res = link.await_result(msg.request_id)
    assert res is not None and res.label == "thing1"
    assert link.counters["results"] == 1


def test_lost_ack_forces_one_resend(bus: Bus) -> None:
    edge = StandInEdge(bus, drop_first_ack={(1, 0)})
    link = EdgeLink(bus, Stamper("r0"), FAST)
    out = link.send_view(_view())
    assert (out.status, out.sends) == (ACKED, 2)
    assert [v.attempt for v in edge.views] == [0, 1]
    assert link.counters["view_resends"] == 1 and link.counters["ack_timeouts"] == 1


def test_no_edge_gives_up_after_bounded_resends(bus: Bus) -> None:
    link = EdgeLink(bus, Stamper("r0"), FAST)
    seen: list[int] = []
    bus.subscribe(channels.RC_VIEW, view_t, lambda m: seen.append(m.attempt))
    out = link.send_view(_view())
    assert out.status == NO_ACK and out.sends == FAST.max_resends + 1
    assert seen == [0, 1, 2]
    assert link.await_result("nobody", 0.05) is None
    assert link.counters["result_timeouts"] == 1


def test_busy_then_ok(bus: Bus) -> None:
    edge = StandInEdge(bus, busy_first={(1, 0)})
    link = EdgeLink(bus, Stamper("r0"), FAST)
    out = link.send_view(_view())
    assert (out.status, out.sends) == (ACKED, 2)
    assert link.counters["acks_busy"] == 1 and len(edge.views) == 2


def test_bad_payload_is_final(bus: Bus) -> None:
    def reject(m: Any) -> None:
        ack = view_ack_t()
        ack.request_id, ack.view_index = m.request_id, m.view_index
        ack.status, ack.detail = view_ack_t.STATUS_BAD_PAYLOAD, "bad header"
        bus.publish(ACK_R0, ack)

    bus.subscribe(channels.RC_VIEW, view_t, reject)
    link = EdgeLink(bus, Stamper("r0"), FAST)
    out = link.send_view(_view())
    assert (out.status, out.sends, out.detail) == (BAD_PAYLOAD, 1, "bad header")


def test_foreign_and_malformed_messages_are_ignored(bus: Bus) -> None:
    edge = StandInEdge(bus)
    link = EdgeLink(bus, Stamper("r0"), FAST)
    stray = view_ack_t()
    stray.request_id = "someone-else"
    bus.publish(ACK_R0, stray)
    bus.publish_raw(ACK_R0, b"\x00garbage")
    bus.publish_raw(RESULT_R0, np.arange(7, dtype=np.uint8).tobytes())
    out = link.send_view(_view())
    assert out.status == ACKED
    assert link.counters["foreign_acks"] == 1
    assert bus.rejected[ACK_R0] == 1 and bus.rejected[RESULT_R0] == 1
    assert len(edge.views) == 1


def test_edge_hub_restart_is_survived() -> None:
    import socket

    from lcmtypes.transport import ensure_hub

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"tcpq://127.0.0.1:{port}"
    hub = ensure_hub(url)
    assert hub is not None
    agent_bus = Bus(url)
    link = EdgeLink(agent_bus, Stamper("r0"), FAST)
    hub.stop()  # the edge server (and its hub) goes away
    out = link.send_view(_view())
    assert out.status == NO_ACK and link.counters["publish_errors"] >= 1
    hub = ensure_hub(url)  # ... and comes back
    assert hub is not None
    try:
        edge_bus = Bus(url)
        edge = StandInEdge(edge_bus)
        pump = Pump(edge_bus)
        pump.start()
        out = link.send_view(_view())
        # the first send after the hub's return may race the client's reconnection: the view
        # is re-sent and the edge may answer the re-send DUPLICATE — delivered either way
        assert out.status in (ACKED, DUPLICATE)
        assert len(edge.views) >= 1
        pump.stop()
        edge_bus.close()
    finally:
        agent_bus.close()
        hub.stop()


POLLING = LinkConfig(
    ack_timeout_s=0.05, max_resends=2, busy_backoff_s=0.01, result_timeout_s=2.0, result_poll_s=0.2
)


def test_a_lost_result_is_recovered_by_the_result_poll(bus: Bus) -> None:
    # found by bench/faults.py: over udpm a lost result_t left the object unanswered
    edge = StandInEdge(bus, lose_results=1)
    link = EdgeLink(bus, Stamper("r0"), POLLING)
    msg = _view()
    assert link.send_view(msg).status == ACKED
    res = link.await_result(msg.request_id)
    assert res is not None and res.label == "thing1"
    assert edge.results_lost == [msg.request_id] and edge.results_sent == [msg.request_id]
    assert link.counters["result_polls"] >= 1 and link.counters["result_timeouts"] == 0


def test_an_edge_that_forgot_the_request_gets_all_its_views_again(bus: Bus) -> None:
    edge = StandInEdge(bus, answer_results=False)
    link = EdgeLink(bus, Stamper("r0"), POLLING)
    views = [_view(i, 2) for i in range(2)]
    views[1].request_id = views[0].request_id
    for v in views:
        assert link.send_view(v).status == ACKED
    edge._have.clear()  # the edge restarted (kill -9): it knows nothing of the request
    edge.answer_results = True
    res = link.await_result(views[0].request_id)
    assert res is not None and res.views_received == 2
    assert link.counters["requests_resent"] == 1
    # view 1 came back as the poll (a skipped placeholder), view 0 was sent again in full
    assert [s[1:] for s in edge.skips] == [(1, "result poll")]
    assert [(v.view_index, v.n_decoded > 0) for v in edge.views[2:]] == [(0, True)]


def test_a_hub_restart_while_waiting_does_not_end_the_link() -> None:
    # found by bench/faults.py (soak, hub restart): the dead tcpq socket's OSError from
    # handle_timeout escaped await_result and ended the robot's mission
    import socket
    import time

    from lcmtypes.transport import ensure_hub

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        url = f"tcpq://127.0.0.1:{s.getsockname()[1]}"
    hub = ensure_hub(url)
    assert hub is not None
    robot_bus, edge_bus = Bus(url), Bus(url)
    patient = LinkConfig(ack_timeout_s=1.0, result_timeout_s=30.0, result_poll_s=0.5)
    link = EdgeLink(robot_bus, Stamper("r0"), patient)
    edge = StandInEdge(edge_bus, lose_results=1)
    pump = Pump(edge_bus)
    pump.start()
    time.sleep(0.3)
    msg = _view()
    try:
        for _ in range(10):  # on a loaded machine the edge's subscription may reach the hub late
            if link.send_view(msg).status == ACKED:
                break
        assert edge.results_lost == [msg.request_id]
        hub.stop()  # the edge's hub restarts while the robot waits for the result
        link.pump(0.3)  # the robot's socket is dead now: receiving fails
        hub = ensure_hub(url)
        assert hub is not None
        pump.stop()  # the edge re-attaches with its state (the daemon's bridge does)
        edge_bus.close()
        edge_bus = Bus(url)
        edge = StandInEdge(edge_bus)
        edge._have[msg.request_id] = {0}
        edge.results_lost.append(msg.request_id)
        pump = Pump(edge_bus)
        pump.start()
        res = link.await_result(msg.request_id)  # the poll reconnects; the edge re-sends
        assert res is not None and res.label == "thing1"
        assert link.counters["receive_errors"] >= 1
    finally:
        pump.stop()
        edge_bus.close()
        robot_bus.close()
        if hub is not None:
            hub.stop()
