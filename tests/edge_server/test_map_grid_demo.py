"""`edge_server.eval.grid_demo` scores what the demo writes (map.pgm + map.yaml, truth.json, the
LCM log's RC_SCAN poses) by the same rule as the eval: a demo-like output directory built from the
small room's frames (the robot started off the world's origin, turned 30°) scores as the eval
scores the same frames directly."""

from __future__ import annotations

import json
import math
from pathlib import Path

import lcm
import pytest

from agent.messages import Stamper, scan_msg
from agent.scan import depth_scan
from edge_server.eval import grid as grid_eval
from edge_server.eval.grid_demo import DemoOutputError, main, score_output, to_world
from edge_server.map.export import write_ros_map
from edge_server.map.occupancy import OccupancyGrid, Scan
from lcmtypes import channels
from tests.edge_server.test_map_grid_eval import WORLD


def test_demo_output_scores_like_the_eval(tmp_path: Path) -> None:
    world_file = tmp_path / "small.toml"
    world_file.write_text(WORLD)
    start = [0.4, -0.3, math.radians(30)]
    # odometry poses (the robot's frame from its start), the eval's two turns in the world
    odom = [(x, x, 2 * math.pi * k / 8) for x in (0.0, -0.8) for k in range(8)]
    world_poses = [to_world(p, start) for p in odom]
    world, views = grid_eval.render_views(str(world_file), world_poses)
    direct, _ = grid_eval.evaluate_views(world, views)
    grid = OccupancyGrid(0.05)
    out = tmp_path / "out"
    out.mkdir()
    log = lcm.EventLog(str(out / "demo.lcmlog"), "w", overwrite=True)
    st = Stamper("robot0")
    for i, (p, (_, frame)) in enumerate(zip(odom, views, strict=True)):
        s = depth_scan(frame)
        msg = scan_msg(st.header(channels.RC_SCAN), p, s, (0.0, 0.0))
        log.write_event(i * 1000, channels.RC_SCAN, msg.encode())
        grid.integrate(Scan.from_lcm(msg))  # what the edge does with it, in the odometry frame
    log.close()
    write_ros_map(grid, out / "map.pgm")
    (out / "truth.json").write_text(json.dumps({"name": str(world_file), "start_pose": start}))
    got, n = score_output(out)
    assert n == len(odom)
    assert got.iou == pytest.approx(direct.iou, abs=0.05), (got, direct)
    assert got.free_coverage == pytest.approx(direct.free_coverage, abs=0.05), (got, direct)
    assert got.truth_occupied_seen == pytest.approx(direct.truth_occupied_seen, rel=0.15)
    assert main([str(out), "--json", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text())["runs"][0]["scans"] == len(odom)
    (out / "map.yaml").unlink()
    with pytest.raises(DemoOutputError, match=r"map\.yaml"):
        score_output(out)
    assert main([str(out)]) == 1
