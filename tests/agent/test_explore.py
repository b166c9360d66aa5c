"""Frontier exploration: the agent's own grid (pure), the tour heuristic, and the mission exploring
a small generated room against the emulated robot (real Create 2 driver on the emulator's pty,
the simulated camera over its socket, the emulated bumper, a memq:// bus with the stand-in edge)."""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.config import (
    AgentConfig,
    BaseConfig,
    CameraConfig,
    ExploreConfig,
    LinkConfig,
    SurveyConfig,
)
from agent.devices import Create2Base
from agent.explore import ExploreGrid
from agent.link import EdgeLink
from agent.messages import Stamper
from agent.mission import Mission
from agent.scan import Scan
from agent.survey import path_length, tour_order
from firmware_bridge.oi.driver import Create2
from lcmtypes.transport import Bus
from tests.agent.receiver import StandInEdge
from tests.deps import require

SCALE = 8.0
ROOM_SEED = 25  # 5.6 m x 5.0 m, L-shaped, one side table, six objects


def _box_scan(pose: tuple[float, float, float], hx: float, hy: float) -> Scan:
    """A 60° scan inside an empty axis-aligned room ±hx, ±hy (hits on the walls within 3.5 m,
    free floor to 3.5 m otherwise)."""
    n, fov = 120, math.radians(60.0)
    inc = fov / n
    ranges = np.zeros(n, np.float32)
    for i in range(n):
        th = pose[2] - fov / 2 + inc / 2 + i * inc
        c, s = math.cos(th), math.sin(th)
        ts = [(w - pose[0]) / c for w in (hx, -hx) if abs(c) > 1e-9]
        ts += [(w - pose[1]) / s for w in (hy, -hy) if abs(s) > 1e-9]
        t = min(v for v in ts if v > 0)
        ranges[i] = t if t < 3.5 else -3.5
    return Scan(-fov / 2 + inc / 2, inc, 0.0, 4.0, ranges)


def test_grid_frontier_moves_on_and_ends_when_the_room_is_seen() -> None:
    g = ExploreGrid(cover_range_m=2.5)
    here = (0.0, 0.0)
    stations = 0
    while stations < 30:
        for k in range(8):
            pose = (here[0], here[1], k * math.pi / 4)
            g.integrate(pose, _box_scan(pose, 4.0, 2.0))
        g.mark_free(*here)
        goal = g.next_goal(here)
        if goal is None:
            break
        assert abs(goal.x) < 4.0 and abs(goal.y) < 2.0  # never outside the walls
        here = (goal.x, goal.y)
        stations += 1
    assert 1 <= stations < 30  # a 8 m x 4 m room needs more than one turn, and ends
    assert g.free().any() and g.known_area_m2() >= 0.9 * 8.0 * 4.0
    occ = g.occupied()
    assert occ[g.cell(3.95, 0.0)] or occ[g.cell(4.05, 0.0)]  # the east wall was hit


def test_path_goes_round_a_wall_and_a_blocked_goal_is_refused() -> None:
    g = ExploreGrid()
    g.logodds[:] = -1.0  # all free
    for y in np.arange(-1.0, 1.01, 0.05):  # a wall x = 0, y in [-1, 1]
        g.mark_blocked(0.0, float(y), 0.05)
    got = g.path_to((-1.0, 0.0), (1.0, 0.0))
    assert got is not None
    path, length = got
    assert length > 2.4  # round the wall's end, not through it (straight: 2.0 m)
    assert max(abs(p[1]) for p in path) > 1.0
    assert g.path_to((-1.0, 0.0), (0.0, 0.5)) is None  # inside the wall
    g.mark_blocked(2.0, 2.0, 0.5)  # a goal beside a bumped obstacle is not traversable
    assert not g.is_traversable(2.0, 2.0)


def test_tour_is_a_permutation_no_longer_than_nearest_neighbour_and_fixes_a_bad_greedy() -> None:
    rng = random.Random(3)
    for _ in range(30):
        n = rng.randint(2, 7)
        pts = [(rng.uniform(0, 8), rng.uniform(0, 8)) for _ in range(n)]
        start = [math.dist((0, 0), p) for p in pts]
        cost = [[math.dist(a, b) for b in pts] for a in pts]
        order = tour_order(start, cost)
        assert sorted(order) == list(range(n))
        best = min(path_length(list(p), start, cost) for p in itertools.permutations(range(n)))
        assert path_length(order, start, cost) <= best * 1.25
    # nearest neighbour goes right (1 m) then must come back past the start (2 m, 2 m, 6 m ...)
    pts = [(1.0, 0.0), (-1.5, 0.0), (-3.0, 0.0), (5.0, 0.0)]
    start = [math.dist((0, 0), p) for p in pts]
    cost = [[math.dist(a, b) for b in pts] for a in pts]
    greedy = [0, 1, 2, 3]
    assert path_length(tour_order(start, cost), start, cost) < path_length(greedy, start, cost)


@pytest.fixture
def room(tmp_path: Path) -> Iterator[dict[str, Any]]:
    require("open3d", "sim")
    from firmware_bridge.camera.remote import RemoteCamera
    from firmware_bridge.sim.generate import generate
    from firmware_bridge.sim.robot import EmulatedRobot

    world = generate(ROOM_SEED)
    robot = EmulatedRobot(
        world, f"unix:{tmp_path / 'cam.sock'}", time_scale=SCALE, rate_hz=None, seed=3
    )
    info = robot.start()
    driver = Create2(info["serial"], time_scale=SCALE)
    driver.connect()
    camera = RemoteCamera(info["camera"])
    bus = Bus("memq://")
    edge = StandInEdge(bus)
    yield {"world": world, "robot": robot, "base": Create2Base(driver), "camera": camera,
           "bus": bus, "edge": edge, "camera_address": info["camera"]}  # fmt: skip
    camera.close()
    driver.close()
    bus.close()
    robot.stop()


def test_mission_explores_a_generated_room_without_survey_spots(room: dict[str, Any]) -> None:
    world = room["world"]
    assert world.survey == ()
    cfg = AgentConfig(
        base=BaseConfig(time_scale=SCALE, settle_s=0.0, move_timeout_s=40.0),
        camera=CameraConfig(kind="remote", address=room["camera_address"]),
        survey=SurveyConfig(steps=8),
        explore=ExploreConfig(enabled=True, budget_s=1500.0, max_stations=25),
        link=LinkConfig(result_timeout_s=5.0),
    )
    link = EdgeLink(room["bus"], Stamper("explorer"), cfg.link)
    m = Mission(cfg, room["base"], room["camera"], link, Stamper("explorer"))
    cands = m.survey()
    stations = m.counters["explore_stations"]
    assert stations >= 2, m.counters
    # the floor the robot can stand on was seen (the L's cut-out corner and tables excluded)
    sx, sy, sth = world.start
    area = world.size_x * world.size_y - sum(b.length * b.thickness for b in world.walls)
    assert m.grid.known_area_m2() >= 0.8 * area, (m.grid.known_area_m2(), area)
    # the grid's odometry frame: its origin is the start pose; objects seen where they stand
    c, s = math.cos(sth), math.sin(sth)
    floor = [p for p in world.objects if p.on == "floor"]
    found = 0
    for p in floor:
        dx, dy = p.x - sx, p.y - sy
        ox, oy = c * dx + s * dy, -s * dx + c * dy
        found += any(math.hypot(q.xyz[0] - ox, q.xyz[1] - oy) < 0.35 for q in cands)
    assert found >= len(floor) - 1, (found, len(floor), [q.xyz for q in cands])
    # bumps (if any) were counted and left on the robot's grid; the mission went on
    if room["robot"].contacts:
        assert m.counters["motion_failures"] >= 1
