"""The typed bus over memq://: dispatch, and malformed or foreign messages counted, not raised."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from lcmtypes import channels, versions
from lcmtypes import robocloud as rc
from lcmtypes.errors import TransportError
from lcmtypes.transport import DEFAULT_RECV_BUF, Bus, parse_url
from tests.lcmtypes.samples import SAMPLES


def test_publish_subscribe_round_trip() -> None:
    bus = Bus("memq://")
    got: list[Any] = []
    bus.subscribe(channels.RC_VIEW, rc.view_t, got.append)
    bus.publish(channels.RC_VIEW, SAMPLES["view_t"]())
    assert bus.drain() == 1
    assert got[0].request_id == "robot-1/obj-3"
    assert bus.received[channels.RC_VIEW] == 1


def test_malformed_and_foreign_messages_are_counted_not_raised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bus = Bus("memq://")
    got: list[Any] = []
    bus.subscribe(channels.RC_RESULT, rc.result_t, got.append)
    bus.publish_raw(channels.RC_RESULT, b"\x00garbage")
    bus.publish(channels.RC_RESULT, SAMPLES["view_ack_t"]())  # a foreign type on the channel
    bus.publish(channels.RC_RESULT, SAMPLES["result_t"]())
    assert bus.drain() == 3
    assert [m.label for m in got] == ["mug"]
    assert bus.rejected[channels.RC_RESULT] == 2
    assert "RC_RESULT" in caplog.text and "not a valid result_t" in caplog.text


def test_handler_exception_is_counted_and_the_loop_goes_on() -> None:
    bus = Bus("memq://")
    seen: list[int] = []

    def handler(msg: Any) -> None:
        seen.append(msg.seq)
        if msg.seq == 0:
            raise RuntimeError("boom")

    bus.subscribe("T", rc.header_t, handler)
    for seq in range(2):
        h = SAMPLES["header_t"]()
        h.seq = seq
        bus.publish("T", h)
    bus.drain()
    assert seen == [0, 1]
    assert bus.handler_errors["T"] == 1


@pytest.mark.parametrize(
    "url", ["http://x", "udpm://239.255.76.67", "tcpq://:7700", "udpm://239.255.76.67:notaport"]
)
def test_bad_urls_are_rejected(url: str) -> None:
    with pytest.raises(TransportError):
        parse_url(url)


def test_udpm_gets_a_receive_buffer_unless_given() -> None:
    assert (
        f"recv_buf_size={DEFAULT_RECV_BUF}"
        in parse_url("udpm://239.255.76.67:7667?ttl=1").with_defaults()
    )
    assert (
        "recv_buf_size=1000"
        in parse_url("udpm://239.255.76.67:7667?ttl=1&recv_buf_size=1000").with_defaults()
    )
    assert parse_url("tcpq://127.0.0.1:7700").with_defaults() == "tcpq://127.0.0.1:7700"


# ---- protocol revisions (lcmtypes/versions.py) ------------------------------------------------
V1 = Path(__file__).parent / "golden_v1"


def _v1(name: str) -> bytes:
    """A real protocol-1 message: the golden encoding committed with revision 1's schemas."""
    return bytes.fromhex((V1 / f"{name}.hex").read_text().strip())


def test_v1_fingerprints_are_the_committed_v1_encodings() -> None:
    for name, fp in versions.HISTORY[1].items():
        assert _v1(name)[:8] == fp.to_bytes(8, "big"), name
        assert getattr(rc, name)._get_packed_fingerprint() != fp.to_bytes(8, "big"), name


def test_an_older_robot_is_refused_with_one_clear_line(caplog: pytest.LogCaptureFixture) -> None:
    bus = Bus("memq://", role="edge")
    got: list[Any] = []
    bus.subscribe(channels.RC_VIEW, rc.view_t, got.append)
    for _ in range(3):
        bus.publish_raw(channels.RC_VIEW, _v1("view_t"))
    bus.publish(channels.RC_VIEW, SAMPLES["view_t"]())
    assert bus.drain() == 4
    assert len(got) == 1  # only the current revision's view reaches the handler
    assert bus.refused[channels.RC_VIEW] == 3 and bus.rejected[channels.RC_VIEW] == 3
    lines = [r.getMessage() for r in caplog.records if "speaks protocol" in r.getMessage()]
    assert lines == [
        f"RC_VIEW: robot (robot_id 'robot-1') speaks protocol v1, this edge speaks "
        f"v{versions.PROTOCOL}: its messages are refused (upgrade one end; a v1 view_t)"
    ]
    assert "not a valid" not in caplog.text  # not reported as garbage


def test_an_older_edge_is_refused_by_the_agent(caplog: pytest.LogCaptureFixture) -> None:
    bus = Bus("memq://", role="agent")
    bus.subscribe(channels.RC_RESULT, rc.result_t, lambda m: None)
    bus.subscribe(channels.RC_STATUS, rc.status_t, lambda m: None)
    bus.publish_raw(channels.RC_RESULT, _v1("result_t"))
    bus.publish_raw(channels.RC_STATUS, _v1("status_t"))
    bus.drain()
    assert "RC_RESULT: edge (robot_id 'robot-1') speaks protocol v1, this agent speaks" in (
        caplog.text
    )
    assert bus.refused[channels.RC_RESULT] == 1 and bus.refused[channels.RC_STATUS] == 1


def test_a_newer_peer_whose_messages_still_decode_is_refused_by_its_header(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bus = Bus("memq://", role="agent")
    got: list[Any] = []
    bus.subscribe(channels.RC_STATUS, rc.status_t, got.append)
    msg = SAMPLES["status_t"]()
    msg.header.protocol, msg.header.sender_id = versions.PROTOCOL + 1, "edge-9"
    bus.publish_raw(channels.RC_STATUS, msg.encode())  # raw: publish() would stamp ours
    bus.drain()
    assert got == []
    assert f"RC_STATUS: edge 'edge-9' speaks protocol v{versions.PROTOCOL + 1}" in caplog.text


def test_a_revision_2_scan_is_refused_with_one_clear_line(caplog: pytest.LogCaptureFixture) -> None:
    """Revision 3 changed scan_t only (the column model): a revision-2 robot's scan, the golden
    encoding committed with revision 2, is named as such; its other types still decode and are
    refused by their header's revision."""
    v2 = bytes.fromhex((Path(__file__).parent / "golden_v2" / "scan_t.hex").read_text().strip())
    assert v2[:8] == versions.HISTORY[2]["scan_t"].to_bytes(8, "big")
    assert rc.scan_t._get_packed_fingerprint() != v2[:8]
    bus = Bus("memq://", role="edge")
    got: list[Any] = []
    bus.subscribe(channels.RC_SCAN, rc.scan_t, got.append)
    bus.subscribe(channels.RC_POSE, rc.pose_t, got.append)
    bus.publish_raw(channels.RC_SCAN, v2)
    old_pose = SAMPLES["pose_t"]()
    old_pose.header.protocol = 2
    bus.publish_raw(channels.RC_POSE, old_pose.encode())
    bus.drain()
    assert got == [] and bus.refused[channels.RC_SCAN] == 1
    assert (
        f"RC_SCAN: robot (robot_id 'robot-1') speaks protocol v2, this edge speaks "
        f"v{versions.PROTOCOL}: its messages are refused (upgrade one end; a v2 scan_t)"
    ) in caplog.text
    assert "speaks protocol v2" in caplog.text.split("RC_POSE", 1)[-1]


def test_publish_stamps_the_revision_and_unknown_garbage_is_still_garbage(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bus = Bus("memq://")
    got: list[Any] = []
    bus.subscribe(channels.RC_VIEW_ACK, rc.view_ack_t, got.append)
    ack = rc.view_ack_t()  # header.protocol 0 until published
    bus.publish(channels.RC_VIEW_ACK, ack)
    bus.publish_raw(channels.RC_VIEW_ACK, b"\x01" * 40)
    bus.drain()
    assert [m.header.protocol for m in got] == [versions.PROTOCOL]
    assert bus.refused[channels.RC_VIEW_ACK] == 0 and bus.rejected[channels.RC_VIEW_ACK] == 1
    assert "not a valid view_ack_t" in caplog.text


def test_robot_id_is_read_at_byte_8_in_every_revision() -> None:
    assert versions.robot_id_of(_v1("view_t")) == "robot-1"
    assert versions.robot_id_of(SAMPLES["view_t"]().encode()) == "robot-1"
    assert versions.robot_id_of(b"\x00" * 12) == "?"
