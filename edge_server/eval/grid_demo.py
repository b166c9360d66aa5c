"""Score what the demo produced: its `map.pgm` + `map.yaml` against the simulated world's truth.

`python -m edge_server.eval.grid_demo OUT_DIR [--json FILE]` reads a finished demo's output
directory (`python -m edge_server.demo --out OUT_DIR`): the exported ROS map (the edge's grid,
built from the agent's scans at its **odometry** poses through LCM and the daemons), the world's
truth (`truth.json`: start pose, tables, objects) and the mission's LCM log (`demo.lcmlog`: every
`RC_SCAN` with the pose it was taken at). The camera's frames are rendered again at those poses
(taken into the world frame from the start pose; odometry drift makes them approximate) to know
which cells the camera saw; then the same rule as `edge_server.eval.grid` scores the PGM's
classes (0 occupied, 254 free, 205 unknown — decoded with the YAML's thresholds): occupied IoU
with one-cell tolerance over the seen cells, and the share of the seen floor called free.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from edge_server.eval.grid import GridScore, cell_centres, mark, render_views, score, truth_at
from edge_server.map.occupancy import OccupancyGrid


class DemoOutputError(Exception):
    """The output directory lacks a file the score needs, or holds one it cannot read."""


def read_ros_map(pgm: Path, yaml_path: Path) -> OccupancyGrid:
    """A map_server map as a grid whose classes are the PGM's (occupied +4, free -4, unknown 0
    log-odds), decoded the way map_server does: p = (255 - pixel) / 255 against the YAML's
    thresholds; image row 0 is the largest y."""
    import cv2

    try:
        meta = _flat_yaml(yaml_path.read_text())
        img = cv2.imread(str(pgm), cv2.IMREAD_UNCHANGED)
    except (OSError, ValueError) as e:
        raise DemoOutputError(f"cannot read {yaml_path} / {pgm}: {e}") from e
    if img is None or img.ndim != 2:
        raise DemoOutputError(f"{pgm} is not a grey image")
    p = (255.0 - img.astype(np.float64)) / 255.0
    lo = np.zeros(img.shape, dtype=np.float32)
    lo[p >= float(meta["occupied_thresh"])] = 4.0
    lo[p <= float(meta["free_thresh"])] = -4.0
    g = OccupancyGrid(float(meta["resolution"]))
    g.restore((float(meta["origin"][0]), float(meta["origin"][1])), lo[::-1].copy())
    return g


def _flat_yaml(text: str) -> dict[str, Any]:
    """map_server's YAML as `export.map_yaml` writes it: flat `key: value`, JSON-like values."""
    out: dict[str, Any] = {}
    for line in text.splitlines():
        if line.strip():
            k, v = line.split(":", 1)
            try:
                out[k.strip()] = json.loads(v.strip())
            except ValueError:
                out[k.strip()] = v.strip()
    return out


def scan_poses(log: Path) -> list[tuple[float, float, float]]:
    """The odometry pose of every RC_SCAN in an LCM log, in log order."""
    import lcm

    from lcmtypes import channels
    from lcmtypes.robocloud import scan_t

    out = []
    try:
        events = lcm.EventLog(str(log), "r")
    except (OSError, ValueError) as e:
        raise DemoOutputError(f"cannot read LCM log {log}: {e}") from e
    try:
        for ev in events:
            if str(ev.channel).split(".", 1)[0] != channels.RC_SCAN:
                continue
            m = scan_t.decode(ev.data)
            out.append((float(m.pose.x), float(m.pose.y), float(m.pose.theta)))
    except OSError:  # lcm's EventLog ends with OSError at end of file (DESIGN.md §10)
        pass
    return out


def to_world(p: tuple[float, float, float], start: list[float]) -> tuple[float, float, float]:
    c, s = math.cos(start[2]), math.sin(start[2])
    return (start[0] + c * p[0] - s * p[1], start[1] + s * p[0] + c * p[1], start[2] + p[2])


def to_odom(xy: npt.NDArray[np.float64], start: list[float]) -> npt.NDArray[np.float64]:
    c, s = math.cos(start[2]), math.sin(start[2])
    d = xy - np.asarray(start[:2])
    out: npt.NDArray[np.float64] = np.stack(
        (c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]), 1
    )
    return out


def score_output(out_dir: Path, seed: int = 0) -> tuple[GridScore, int]:
    """(the score of OUT_DIR/map.pgm, frames rendered)."""
    from edge_server.eval.grid import seen_points

    for name in ("map.pgm", "map.yaml", "truth.json", "demo.lcmlog"):
        if not (out_dir / name).is_file():
            raise DemoOutputError(f"{out_dir / name} is missing (run the demo with --out first)")
    truth: dict[str, Any] = json.loads((out_dir / "truth.json").read_text())
    start = [float(v) for v in truth["start_pose"]]
    grid = read_ros_map(out_dir / "map.pgm", out_dir / "map.yaml")
    poses = [to_world(p, start) for p in scan_poses(out_dir / "demo.lcmlog")]
    if not poses:
        raise DemoOutputError(f"no RC_SCAN in {out_dir / 'demo.lcmlog'}")
    world, views = render_views(str(truth["name"]), poses, seed)
    allp, floor = seen_points(views)
    seen, floor_seen = mark(grid, to_odom(allp, start)), mark(grid, to_odom(floor, start))
    x, y = cell_centres(grid)  # odometry frame -> world frame for the truth
    c, s = math.cos(start[2]), math.sin(start[2])
    xw, yw = start[0] + c * x - s * y, start[1] + s * x + c * y
    return score(grid, truth_at(xw, yw, world), seen, floor_seen), len(poses)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m edge_server.eval.grid_demo", description=__doc__)
    ap.add_argument("out_dirs", type=Path, nargs="+", help="demo output directories")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    runs = []
    for d in args.out_dirs:
        try:
            sc, n = score_output(d)
        except DemoOutputError as e:
            print(f"{d}: {e}", file=sys.stderr)
            return 1
        print(f"{d}: IoU {sc.iou:.3f}, free {sc.free_coverage:.3f} ({n} scans)")
        runs.append({"out": str(d), "scans": n,
                     **{k: (round(v, 4) if isinstance(v, float) else v)
                        for k, v in sc.__dict__.items()}})  # fmt: skip
    if args.json:
        doc = {"command": "python -m edge_server.eval.grid_demo " + " ".join(argv or sys.argv[1:]),
               "runs": runs}  # fmt: skip
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
