"""An edge service assembled in the test's own event loop from real parts (a real worker pool,
real LCM through the test module's hub, a real SQLite map, optionally the public-cloud simulator
over real HTTP), so that a fault test can reach each part to break it."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

from edge_server.cloud.service import Phase, open_phase
from edge_server.daemon.config import EdgeConfig
from edge_server.daemon.pool import SwappablePool, make_pool
from edge_server.daemon.service import EdgeService
from edge_server.http.metrics import Registry
from edge_server.map.service import MapService
from lcmtypes import channels
from lcmtypes import robocloud as rc
from lcmtypes.aio import AsyncBridge
from lcmtypes.transport import Bus


@dataclass
class Robot:
    """The test's side of the bus: acks, interim answers and results addressed to `name`."""

    bus: Bus
    name: str
    acks: list[Any] = field(default_factory=list)
    interims: list[Any] = field(default_factory=list)
    results: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        for base, typ, out in (
            (channels.RC_VIEW_ACK, rc.view_ack_t, self.acks),
            (channels.RC_INTERIM, rc.interim_t, self.interims),
            (channels.RC_RESULT, rc.result_t, self.results),
        ):  # the robot's own channels, as the agent subscribes them
            self.bus.subscribe(
                channels.exact(channels.for_robot(base, self.name)), typ, self._mine(out)
            )
        self.bridge = AsyncBridge(self.bus)
        self.bridge.start()

    def _mine(self, out: list[Any]) -> Any:
        def handler(m: Any) -> None:
            if m.header.robot_id == self.name:
                out.append(m)

        return handler

    def send(self, view: Any) -> None:
        self.bus.publish(channels.RC_VIEW, view)

    async def wait(self, pred: Any, timeout: float = 60.0, what: str = "") -> None:
        for _ in range(int(timeout / 0.05)):
            if pred():
                return
            await asyncio.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what or pred}")


@dataclass
class Edge:
    service: EdgeService
    pool: SwappablePool
    map: MapService
    bus: Bus
    phase: Phase | None


@contextlib.asynccontextmanager
async def edge(
    cfg: EdgeConfig, *, with_cloud: bool = False, knowledge: Any = None
) -> AsyncIterator[Edge]:
    """The daemon's parts (app.py's cleanup contexts, minus HTTP) in this loop."""
    map_service = MapService(cfg.map.db_path, cfg.map.merge_radius_m)
    pool = make_pool(cfg.work)
    session = aiohttp.ClientSession() if with_cloud else None
    phase = open_phase(cfg.cloud, session) if session is not None else None
    bus = Bus(cfg.link.lcm_url, role="edge")
    service = EdgeService(
        cfg, bus, pool, phase.transition if phase else None, map_service, Registry(), "other",
        knowledge=knowledge,
    )  # fmt: skip
    bridge = AsyncBridge(bus)
    bridge.start()
    service.start()
    try:
        yield Edge(service, pool, map_service, bus, phase)
    finally:
        bridge.stop()
        await service.stop()
        await pool.aclose()
        if phase is not None:
            await phase.aclose()
        if session is not None:
            await session.close()
        with contextlib.suppress(Exception):  # a test may have closed it already
            map_service.close()


def copy_model(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst
