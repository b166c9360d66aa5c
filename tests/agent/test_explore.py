"""Frontier exploration: the agent's own grid (pure), the tour heuristic, and the mission exploring
a small generated room against the emulated robot (real Create 2 driver on the emulator's pty,
the simulated camera over its socket, the emulated bumper, a memq:// bus with the stand-in edge)."""

from __future__ import annotations

import itertools
import json
import math
import random
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.explore import ExploreGrid
from agent.scan import Scan
from agent.survey import path_length, tour_order
from lcmtypes.transport import Bus
from tests.agent.receiver import Pump, StandInEdge
from tests.deps import require

ROOT = Path(__file__).resolve().parents[2]
SCALE = 4.0  # the demo's: x8 loses objects under load (docs/missions.md)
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def room(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """The emulated robot in its own process on a generated room (as in the demo), the LCM hub
    (tcpq://) and the stand-in edge in this process; the agent runs as its own process too
    (a driver in pytest's process lost its serial stream under load)."""
    require("open3d", "sim")
    from firmware_bridge.sim.generate import generate
    from lcmtypes.transport import ensure_hub

    url = f"tcpq://127.0.0.1:{_free_port()}"
    hub = ensure_hub(url)
    ready = tmp_path / "robot.json"
    log = open(tmp_path / "robot.log", "w")  # noqa: SIM115 - the child writes it
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_bridge.sim.robot", "--generate", str(ROOM_SEED),
         "--camera", f"unix:{tmp_path / 'cam.sock'}", "--time-scale", str(SCALE),
         "--rate", "0", "--seed", "3", "--ready-file", str(ready)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (ready.exists() and ready.stat().st_size) and time.monotonic() < deadline:
        assert proc.poll() is None, (tmp_path / "robot.log").read_text()
        time.sleep(0.1)
    info = json.loads(ready.read_text())
    bus = Bus(url)
    edge = StandInEdge(bus)
    pump = Pump(bus)
    pump.start()
    cfg = tmp_path / "agent.toml"
    cfg.write_text(f"""
[agent]
robot_id = "explorer"
lcm_url = "{url}"
[base]
port = "{info["serial"]}"
time_scale = {SCALE}
settle_s = 0.0
[camera]
kind = "remote"
address = "{info["camera"]}"
[survey]
steps = 8
[explore]
enabled = true
budget_s = 1500.0
max_stations = 25
[viewpoints]
angles_deg = [0.0]
[link]
result_timeout_s = 5.0
""")
    yield {"world": generate(ROOM_SEED), "edge": edge, "cfg": cfg, "log": tmp_path / "robot.log"}
    pump.stop()
    bus.close()
    proc.terminate()
    proc.wait(timeout=30)
    log.close()
    if hub is not None:
        hub.stop()


def test_mission_explores_a_generated_room_without_survey_spots(room: dict[str, Any]) -> None:
    world = room["world"]
    assert world.survey == ()
    run = subprocess.run(
        [sys.executable, "-m", "agent.daemon", "--config", str(room["cfg"]), "--once"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    log = run.stderr
    assert run.returncode == 0, log[-3000:]
    done = re.search(r"explore: done after (\d+) stations \((.*?)\); ([\d.]+) m2 known", log)
    assert done is not None, log[-3000:]
    stations, known = int(done.group(1)), float(done.group(3))
    assert stations >= 2, log[-3000:]
    # the floor the robot can stand on was seen (less the L's cut-out corner)
    area = world.size_x * world.size_y - sum(b.length * b.thickness for b in world.walls)
    assert known >= 0.8 * area, (known, area)
    # the objects it found and viewed are the world's (odometry frame: origin at the start)
    sx, sy, sth = world.start
    c, s = math.cos(sth), math.sin(sth)
    viewed = [v.object_xyz for v in room["edge"].views]
    floor = [p for p in world.objects if p.on == "floor"]
    found = 0
    for p in floor:
        dx, dy = p.x - sx, p.y - sy
        ox, oy = c * dx + s * dy, -s * dx + c * dy
        found += any(math.hypot(q[0] - ox, q[1] - oy) < 0.35 for q in viewed)
    assert found >= len(floor) - 1, (found, len(floor), viewed, log[-2000:])
    # a bump (if any) was a motion failure the mission survived
    if "emulated robot: bumper" in room["log"].read_text():
        assert "failed" in log
