"""Ground truth of a world for scoring maps, and the `python -m firmware_bridge.sim.world` CLI."""

from __future__ import annotations

import json
from typing import Any

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim.world import World, load_world, shipped_worlds


def truth_document(w: World) -> dict[str, Any]:
    """The world's ground truth as one JSON-able document: name, room size, start pose (x m, y m,
    heading rad), survey spots, tables, interior wall blocks and objects (`World.truth()`)."""
    return {
        "name": w.name,
        "room_m": [w.size_x, w.size_y],
        "start_pose": list(w.start),
        "survey_points_m": [list(q) for q in w.survey],
        "tables": [
            {"name": t.name, "position_m": [t.x, t.y], "yaw_rad": t.yaw_rad,
             "size_m": [t.length, t.depth, t.height]}
            for t in w.tables
        ],
        "walls": [
            {"position_m": [b.x, b.y], "yaw_rad": b.yaw_rad, "size_m": [b.length, b.thickness]}
            for b in w.walls
        ],
        "objects": w.truth(),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """`python -m firmware_bridge.sim.world [WORLD]`: print the world's ground truth as JSON
    (object ids, labels, kinds, centres) for scoring maps; `--list` names the shipped worlds."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(
        prog="python -m firmware_bridge.sim.world", description=main.__doc__
    )
    ap.add_argument("world", nargs="?", default="demo")
    ap.add_argument("--list", action="store_true", help="list the shipped worlds")
    args = ap.parse_args(argv)
    if args.list:
        print("\n".join(shipped_worlds()))
        return 0
    try:
        w = load_world(args.world)
    except WorldFileError as exc:
        print(f"world: {exc}", file=sys.stderr)
        return 2
    doc = truth_document(w)
    print(json.dumps(doc, indent=2))
    return 0
