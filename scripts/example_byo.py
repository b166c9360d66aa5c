"""Example input for the bring-your-own-objects tutorial (README, docs/byo.md).

    .venv/bin/python scripts/example_byo.py out/byo

writes `out/byo/meshes/dumbbell/` (5 dumbbells made of trimesh primitives — two balls and a bar,
sizes varying — as OBJ, STL in millimetres, PLY, OFF and GLB y-up: the formats and habits users'
files have), `out/byo/props/` (2 more dumbbells the training never sees) and `out/byo/room.toml`
(a 8 m room: an unseen dumbbell placed by path, a mug, a bottle and a teddy from the catalog).
No mesh file is shipped: they are generated (tests/edge_server/byo_support.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ROOM = """# the tutorial's room (scripts/example_byo.py): a dumbbell by path among catalog objects
name = "byo-tutorial"
seed = 5
[room]
size_m = [8.0, 8.0]
wall_height_m = 2.5
[start]
pose = [0.0, 0.0, 0.0]
[survey]
points_m = [[0.0, 0.0]]

[[objects]]
id = 1
mesh = "props/{mesh}"      # relative to this file
label = "dumbbell"
position_m = [1.9, 0.2]
yaw_deg = 20.0

[[objects]]
id = 2
class = "mug"
instance = 9
position_m = [-1.0, 2.0]

[[objects]]
id = 3
class = "bottle"
instance = 10
position_m = [-1.2, -2.0]
yaw_deg = 90.0

[[objects]]
id = 4
class = "teddy"
instance = 0
position_m = [1.4, -2.0]
yaw_deg = 200.0
"""


def main() -> int:
    from tests.edge_server.byo_support import write_dumbbells

    out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/byo")
    write_dumbbells(out / "meshes" / "dumbbell", 5, seed=0)
    props = write_dumbbells(out / "props", 2, seed=7)
    (out / "room.toml").write_text(ROOM.format(mesh=props[0].name))
    print(f"wrote {out / 'meshes'} (5 dumbbells), {out / 'props'}, {out / 'room.toml'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
