"""Bring your own objects, end to end (issue 19's must-show), through the demo's own processes
(hub, lcm-logger, cloud simulator, emulated robot, edge daemon, agent daemon):

1. `robocloud train --meshes` teaches "dumbbell" from 5 generated meshes in 5 formats (none in
   the catalog);
2. mission 1 in a world file placing a *sixth* dumbbell by path (`mesh = ...`) and two teddies
   (a catalog class the model does not know): the mission cloud answers "dumbbell"; the agent
   records its LCM traffic (`[agent] record_lcm`, the demo's --record);
3. `robocloud label LOG --request ... --as teddy` teaches "teddy" from the two teddies' recorded
   views (no meshes);
4. mission 2, another room layout: the mission cloud answers "teddy" for a teddy (at another
   place and heading) and "dumbbell" for another unseen dumbbell.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests.deps import require
from tests.edge_server.byo_support import write_dumbbells

ROOT = Path(__file__).resolve().parents[2]

ROOM = """name = "{name}"
seed = 5
[room]
size_m = [8.0, 8.0]
wall_height_m = 2.5
[start]
pose = [0.0, 0.0, 0.0]
[survey]
points_m = [[0.0, 0.0]]   # turning at the start sees every object (no exploration)
"""
OBJ_MESH = """[[objects]]
id = {id}
mesh = "{mesh}"
label = "dumbbell"
position_m = [{x}, {y}]
yaw_deg = {yaw}
"""
OBJ_CLASS = """[[objects]]
id = {id}
class = "{cls}"
instance = {inst}
position_m = [{x}, {y}]
yaw_deg = {yaw}
"""


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    p = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout)  # fmt: skip
    assert p.returncode == 0, (p.stdout[-3000:], p.stderr[-5000:])
    return p


def _mission(world: Path, model: Path, out: Path, record: bool) -> dict[str, dict[str, str]]:
    args = ["-m", "edge_server.demo", "--world", str(world), "--model-dir", str(model),
            "--out", str(out), "--time-scale", "6", "--timeout-s", "500"]  # fmt: skip
    _run(args + (["--record"] if record else []), timeout=700)
    doc = json.loads((out / "summary.json").read_text())
    return {f"{o['true_label']}@{i}": o for i, o in enumerate(doc["objects"])}


@pytest.mark.slow
def test_mesh_class_and_log_taught_class_recognised_by_the_mission_cloud(tmp_path: Path) -> None:
    require("open3d", "sim")
    meshes = tmp_path / "meshes"
    write_dumbbells(meshes / "dumbbell", 5, seed=0)
    rooms = tmp_path / "rooms"
    unseen = write_dumbbells(rooms / "props", 2, seed=7, first_format=0)  # not trained on
    model = tmp_path / "models" / "mine"
    cache = tmp_path / "cache"
    _run(["-m", "edge_server.cli", "train", "--meshes", str(meshes), "--model-dir", str(model),
          "--views", "40", "--cache", str(cache)], timeout=600)  # fmt: skip
    assert model.is_symlink()
    classes = json.loads((model / "model_card.json").read_text())["classes"]
    assert "dumbbell" in classes and "teddy" not in classes

    w1 = rooms / "one.toml"
    w1.write_text(
        ROOM.format(name="byo-1")
        + OBJ_MESH.format(id=1, mesh="props/" + unseen[0].name, x=1.9, y=0.2, yaw=20)
        + OBJ_CLASS.format(id=2, cls="teddy", inst=0, x=-1.0, y=2.0, yaw=0)
        + OBJ_CLASS.format(id=3, cls="teddy", inst=1, x=-1.2, y=-2.0, yaw=90)
    )
    got = _mission(w1, model, tmp_path / "out1", record=True)
    assert got["dumbbell@0"]["mission_label"] == "dumbbell", got

    from edge_server.training.label_cmd import read_log

    log = tmp_path / "out1" / "agent.lcmlog"
    views, _ = read_log(log)
    teddies = []
    for req, vs in views.items():
        xyz = next(iter(vs.values())).object_xyz
        if min(math.dist(xyz[:2], p) for p in ((-1.0, 2.0), (-1.2, -2.0))) < 0.5:
            teddies.append(req)
    assert len(teddies) == 2, views.keys()
    _run(["-m", "edge_server.cli", "label", str(log), "--request", teddies[0], "--request",
          teddies[1], "--as", "teddy", "--model-dir", str(model)], timeout=300)  # fmt: skip
    classes = json.loads((model / "model_card.json").read_text())["classes"]
    assert "teddy" in classes and "dumbbell" in classes

    w2 = rooms / "two.toml"
    w2.write_text(
        ROOM.format(name="byo-2")
        + OBJ_CLASS.format(id=1, cls="teddy", inst=0, x=1.9, y=0.2, yaw=140)
        + OBJ_MESH.format(id=2, mesh="props/" + unseen[1].name, x=-1.0, y=2.0, yaw=70)
    )
    got = _mission(w2, model, tmp_path / "out2", record=False)
    assert got["teddy@0"]["mission_label"] == "teddy", got
    assert got["dumbbell@1"]["mission_label"] == "dumbbell", got
