"""The occupancy grid against a small simulated world's truth (`edge_server.eval.grid`): a
7 m x 7 m room with one table, a turn in eight headings at two spots. Every frame's floor counts as
free (the agent's negative floor ranges), returns occupy the obstacle's seen depth (at least the
obstacle depth behind them), and the column model keeps the table's top where the floor under it
was seen from afar."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from edge_server.eval import grid as grid_eval
from firmware_bridge.sim.world import load_world

WORLD = """
name = "small"
seed = 3
[room]
size_m = [7.0, 7.0]
wall_height_m = 2.5
[start]
pose = [0.0, 0.0, 0.0]
[[tables]]
name = "t"
position_m = [1.2, 1.2]
yaw_deg = 0.0
size_m = [0.6, 0.6, 0.5]
"""


def test_small_room_grid_matches_the_truth(tmp_path: Path) -> None:
    path = tmp_path / "small.toml"
    path.write_text(WORLD)
    # a turn in 8 headings at two spots (the mission's survey)
    poses = [(x, x, 2 * math.pi * k / 8) for x in (0.0, -0.8) for k in range(8)]
    world, views = grid_eval.render_views(str(path), poses)
    sc, _ = grid_eval.evaluate_views(world, views)
    assert sc.seen_cells > 1000 and sc.truth_occupied_seen > 50
    assert sc.iou >= 0.9, sc  # 0.94 here
    assert sc.free_coverage >= 0.8, sc
    # without the column model (a 2D scan: no heights, no depths) the floor under the 0.5 m
    # table, seen from afar below its top, clears the top seen from close by: 0.78 here
    flat, _ = grid_eval.evaluate_views(world, views, column=False)
    assert flat.iou < sc.iou - 0.1, (flat, sc)
    assert flat.free_coverage == pytest.approx(sc.free_coverage, abs=0.05), (flat, sc)
    # without the floor's free space (the old scan) the free floor is only the rays to obstacles
    old, _ = grid_eval.evaluate_views(world, views, floor_free=False, thickness_m=0.0, column=False)
    assert old.free_coverage < sc.free_coverage - 0.3, (old, sc)
    assert old.iou < flat.iou, (old, flat)


def test_scoring_counts_tolerance_misses_and_false_cells() -> None:
    g = grid_eval.OccupancyGrid(1.0, thickness_m=0.0)
    g.restore((0.0, 0.0), np.zeros((5, 5), dtype=np.float32))
    truth = np.zeros((5, 5), dtype=bool)
    truth[2, 1:4] = True
    g.logodds[2, 1] = g.logodds[3, 3] = 2.0  # one on truth, one a cell off (tolerated)
    g.logodds[0, 0] = 2.0  # wrong
    g.logodds[4, :] = -2.0  # free floor
    seen = np.ones((5, 5), dtype=bool)
    floor = np.zeros((5, 5), dtype=bool)
    floor[4, :] = floor[0, 4] = True
    sc = grid_eval.score(g, truth, seen, floor)
    assert (sc.truth_occupied_seen, sc.false_occupied, sc.missed_occupied) == (3, 1, 0)
    assert sc.iou == 3 / 4
    assert sc.floor_seen == 6 and sc.free_coverage == 5 / 6  # (0, 4) seen, not called free
    assert load_world("demo").tables  # the eval's default world has tables to score
