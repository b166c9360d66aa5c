"""The edge's work queue: per-robot quotas, served round-robin over robots (pure + asyncio).

One robot that floods views must not starve the others. So each robot has its own FIFO and its
own quota (`per_robot` views queued at most); the consumers take one view from each robot in
turn, so a robot's view waits behind at most one view of every other robot, however many the
flooder has queued. When the whole queue holds `total` views, a robot that has views queued
already is answered BUSY — the flooder, not the others: a robot with nothing queued always gets
one place (so the queue holds at most `total` + robots views; `RequestTable` bounds the robots).

Whatever executes the views (the process pool, or a Ray backend behind the same `Executor`)
sits behind the consumers, not here: this queue only decides order and admission.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict, deque
from typing import Generic, TypeVar

T = TypeVar("T")


class FairQueue(Generic[T]):
    """`offer(robot, item)` admits or refuses (the BUSY reason); `await get()` round-robin."""

    def __init__(self, total: int, per_robot: int) -> None:
        if total < 1 or per_robot < 1:
            raise ValueError("total and per_robot must be >= 1")
        self.maxsize, self.per_robot = total, per_robot
        self._queues: OrderedDict[str, deque[T]] = OrderedDict()  # robots with views queued
        self._size = 0
        self._ready = asyncio.Event()

    def qsize(self) -> int:
        return self._size

    def full(self) -> bool:
        return self._size >= self.maxsize

    def robot_size(self, robot: str) -> int:
        q = self._queues.get(robot)
        return len(q) if q is not None else 0

    def robots(self) -> int:
        """Robots with views waiting."""
        return len(self._queues)

    def offer(self, robot: str, item: T) -> str | None:
        """Queue `item` for `robot`; None when queued, else why it is refused (answer BUSY)."""
        mine = self.robot_size(robot)
        if mine >= self.per_robot:
            return f"robot quota: {mine} views of this robot queued (work.robot_queue_size)"
        if mine and self._size >= self.maxsize:
            return f"work queue full ({self._size} views; {len(self._queues)} robots waiting)"
        q = self._queues.get(robot)
        if q is None:
            q = self._queues[robot] = deque()
        q.append(item)
        self._size += 1
        self._ready.set()
        return None

    def get_nowait(self) -> T:
        """The oldest view of the robot whose turn it is; that robot goes to the back."""
        if not self._queues:
            raise asyncio.QueueEmpty
        robot, q = next(iter(self._queues.items()))
        item = q.popleft()
        self._size -= 1
        if q:
            self._queues.move_to_end(robot)
        else:
            del self._queues[robot]
        if not self._queues:
            self._ready.clear()
        return item

    async def get(self) -> T:
        while not self._queues:
            await self._ready.wait()
        return self.get_nowait()
