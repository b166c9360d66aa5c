"""A stand-in edge server on LCM for the agent's tests: acknowledges views (optionally losing
chosen acknowledgements to force re-sends), decodes every payload, answers one result per
request once all its views arrived."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from lcmtypes import channels, images
from lcmtypes.codec import decode as decode_cloud
from lcmtypes.robocloud import header_t, result_t, view_ack_t, view_t
from lcmtypes.transport import Bus


@dataclass
class Received:
    request_id: str
    object_id: int
    view_index: int
    view_count: int
    attempt: int
    n_points: int
    n_decoded: int
    crop_shape: tuple[int, ...]
    object_xyz: tuple[float, ...]


@dataclass
class StandInEdge:
    """drop_first_ack: (object_id, view_index) pairs whose first acknowledgement is lost.
    busy_first: pairs whose first answer is BUSY. answer_results: publish result_t.
    lose_results: that many results are "lost" (not published); a re-sent view of a request
    already answered gets DUPLICATE and the result again, as the edge daemon does."""

    bus: Bus
    drop_first_ack: set[tuple[int, int]] = field(default_factory=set)
    busy_first: set[tuple[int, int]] = field(default_factory=set)
    answer_results: bool = True
    views: list[Received] = field(default_factory=list)
    dropped: list[tuple[int, int]] = field(default_factory=list)
    results_sent: list[str] = field(default_factory=list)
    lose_results: int = 0
    results_lost: list[str] = field(default_factory=list)
    skips: list[tuple[str, int, str]] = field(default_factory=list)
    scans: int = 0
    poses: int = 0
    statuses: list[Any] = field(default_factory=list)
    _have: dict[str, set[int]] = field(default_factory=dict)
    _seq: int = 0

    def __post_init__(self) -> None:
        self.bus.subscribe(channels.RC_VIEW, view_t, self._on_view)
        self.bus.subscribe(channels.RC_SCAN, Any_(), self._count("scans"))

    def _count(self, name: str) -> Any:
        def h(_msg: Any) -> None:
            setattr(self, name, getattr(self, name) + 1)

        return h

    def _header(self, robot_id: str) -> header_t:
        h = header_t()
        h.robot_id = robot_id
        h.seq = self._seq
        self._seq += 1
        return h

    def _on_view(self, m: Any) -> None:
        if m.skipped:  # placeholders are not modelled, except the link's result polls
            self.skips.append((str(m.request_id), int(m.view_index), str(m.skip_reason)))
            if m.skip_reason == "result poll":
                self._answer(m)
            return
        pts, _cols = decode_cloud(bytes(m.cloud))
        crop = images.decode_jpeg(bytes(m.crop)) if m.crop_size else None
        self.views.append(
            Received(
                m.request_id,
                m.object_id,
                m.view_index,
                m.view_count,
                m.attempt,
                m.n_points,
                len(pts),
                crop.shape if crop is not None else (),
                tuple(m.object_xyz),
            )
        )
        key = (int(m.object_id), int(m.view_index))
        if key in self.drop_first_ack and key not in self.dropped:
            self.dropped.append(key)
            return
        self._answer(m)

    def _answer(self, m: Any) -> None:
        key = (int(m.object_id), int(m.view_index))
        ack = view_ack_t()
        ack.header = self._header(m.header.robot_id)
        ack.request_id = m.request_id
        ack.view_index = m.view_index
        have = self._have.setdefault(m.request_id, set())
        if key in self.busy_first:
            self.busy_first.discard(key)
            ack.status = view_ack_t.STATUS_BUSY
            ack.detail = "queue full"
        elif m.view_index in have:
            ack.status = view_ack_t.STATUS_DUPLICATE
            if m.request_id in self.results_lost and len(have) == m.view_count:
                self.bus.publish(channels.for_robot(channels.RC_VIEW_ACK, m.header.robot_id), ack)
                res = self.result(m, len(have))
                self.bus.publish(channels.for_robot(channels.RC_RESULT, m.header.robot_id), res)
                self.results_sent.append(m.request_id)
                return
        else:
            ack.status = view_ack_t.STATUS_OK
            have.add(int(m.view_index))
        self.bus.publish(channels.for_robot(channels.RC_VIEW_ACK, m.header.robot_id), ack)
        if self.answer_results and len(have) == m.view_count and ack.status == 0:
            if self.lose_results > 0:
                self.lose_results -= 1
                self.results_lost.append(m.request_id)
                return
            res = self.result(m, len(have))
            self.bus.publish(channels.for_robot(channels.RC_RESULT, m.header.robot_id), res)
            self.results_sent.append(m.request_id)

    def result(self, m: Any, received: int) -> result_t:
        r = result_t()
        r.header = self._header(m.header.robot_id)
        r.request_id = m.request_id
        r.object_id = m.object_id
        r.label = f"thing{m.object_id}"
        r.confidence = 1.0
        r.source = result_t.SOURCE_MISSION
        r.winning_view = 0
        r.views_received = received
        r.views_expected = m.view_count
        r.object_xyz = list(m.object_xyz)
        r.stage_names = ["decode"]
        r.stage_ms = [1.0]
        r.n_stages = 1
        r.error_code = result_t.ERROR_NONE
        r.detail = ""
        return r


class Any_:
    """Accept any bytes on a channel (counting only)."""

    __name__ = "any"

    def decode(self, data: bytes) -> bytes:
        return data


class Pump(threading.Thread):
    """Dispatches a bus in the background (for a receiver on its own tcpq connection)."""

    def __init__(self, bus: Bus) -> None:
        super().__init__(daemon=True)
        self.bus = bus
        self.running = True

    def run(self) -> None:
        while self.running:
            self.bus.handle(0.05)

    def stop(self) -> None:
        self.running = False
        self.join(timeout=2)
