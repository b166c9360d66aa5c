"""Per-object request bookkeeping (pure): which views arrived, which are answered, when to fuse.

The unit of work is an object. Views of one request arrive one by one (maybe re-sent, maybe out of
order, maybe never); `RequestTable` decides each view's acknowledgement and tells when a request
is ready to fuse: every expected view answered, or `view_timeout_s` passed since its last view
arrived with every arrived view answered. Times are the caller's monotonic clock in seconds.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Generic, TypeVar

A = TypeVar("A")


class Ack(enum.IntEnum):
    """Mirrors view_ack_t.STATUS_*."""

    OK = 0
    DUPLICATE = 1
    BUSY = 2
    BAD_PAYLOAD = 3


@dataclass
class Request(Generic[A]):
    """One object's request. `answers[i]` is the answer of view i, or None if it failed."""

    key: tuple[str, str]  # (robot id, request id)
    expected: int
    first_s: float
    last_s: float
    arrived: set[int] = field(default_factory=set)
    answers: dict[int, A | None] = field(default_factory=dict)
    errors: dict[int, str] = field(default_factory=dict)

    @property
    def pending(self) -> set[int]:
        return self.arrived - set(self.answers)


class RequestTable(Generic[A]):
    """Open requests of all robots.

    max_open: bound on open requests (memory); a view of a new request beyond it is BUSY.
    view_timeout_s: how long after a request's last view the edge stops waiting for the rest.
    max_views: views per request accepted (view_count is checked against it).
    max_open_per_robot: open requests of one robot; its view of a new request beyond it is BUSY
    (so one robot opening objects without end cannot fill the table for the others).
    """

    def __init__(
        self,
        view_timeout_s: float,
        max_open: int = 1000,
        max_views: int = 16,
        max_open_per_robot: int | None = None,
    ) -> None:
        per_robot = max_open if max_open_per_robot is None else max_open_per_robot
        if view_timeout_s <= 0 or max_open <= 0 or max_views <= 0 or per_robot <= 0:
            raise ValueError("view_timeout_s, max_open, max_views and per robot must be positive")
        self.view_timeout_s = view_timeout_s
        self.max_open = max_open
        self.max_views = max_views
        self.max_open_per_robot = per_robot
        self.open: dict[tuple[str, str], Request[A]] = {}
        self.open_by_robot: dict[str, int] = {}
        self.done: dict[tuple[str, str], float] = {}  # recently finished: late re-sends are dups

    def admit(
        self, robot: str, request: str, index: int, count: int, now: float
    ) -> tuple[Ack, str]:
        """Decide the acknowledgement of one arriving view (before its payload is queued)."""
        key = (robot, request)
        if not 1 <= count <= self.max_views or not 0 <= index < count:
            return (
                Ack.BAD_PAYLOAD,
                f"view {index} of {count} is out of range (max {self.max_views})",
            )
        if key in self.done:
            return Ack.DUPLICATE, "request already answered"
        req = self.open.get(key)
        if req is None:
            if len(self.open) >= self.max_open:
                return Ack.BUSY, f"{len(self.open)} requests open"
            mine = self.open_by_robot.get(robot, 0)
            if mine >= self.max_open_per_robot:
                return Ack.BUSY, f"robot quota: {mine} requests of this robot open"
            req = Request(key, count, now, now)
            self.open[key] = req
            self.open_by_robot[robot] = mine + 1
        if count != req.expected:
            return Ack.BAD_PAYLOAD, f"view_count {count} differs from {req.expected} seen before"
        if index in req.arrived:
            return Ack.DUPLICATE, "view already received"
        req.arrived.add(index)
        req.last_s = now
        return Ack.OK, ""

    def forget_view(self, robot: str, request: str, index: int) -> None:
        """Undo `admit` for a view that could not be queued (it was answered BUSY)."""
        req = self.open.get((robot, request))
        if req is not None:
            req.arrived.discard(index)
            if not req.arrived:
                self._close((robot, request))

    def answer(
        self, robot: str, request: str, index: int, answer: A | None, error: str = ""
    ) -> None:
        req = self.open.get((robot, request))
        if req is None:
            return
        req.answers[index] = answer
        if error:
            req.errors[index] = error

    def ready(self, now: float) -> list[Request[A]]:
        """Requests to fuse now, removed from the table (and remembered as done)."""
        out = []
        for key, req in list(self.open.items()):
            complete = len(req.answers) == req.expected
            timed_out = now - req.last_s >= self.view_timeout_s and not req.pending
            if complete or timed_out:
                out.append(req)
                self._close(key)
                self.done[key] = now
        for key, t in list(self.done.items()):
            if now - t > 10 * self.view_timeout_s:
                del self.done[key]
        return out

    def _close(self, key: tuple[str, str]) -> None:
        del self.open[key]
        left = self.open_by_robot.get(key[0], 1) - 1
        if left > 0:
            self.open_by_robot[key[0]] = left
        else:
            self.open_by_robot.pop(key[0], None)

    def next_deadline(self, now: float) -> float | None:
        """Seconds until the earliest request could time out (None if none is open)."""
        if not self.open:
            return None
        return max(0.0, min(r.last_s + self.view_timeout_s for r in self.open.values()) - now)
