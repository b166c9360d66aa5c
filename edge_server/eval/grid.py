"""How good is the occupancy grid? Score it against a simulated world's truth.

`python -m edge_server.eval.grid [--world demo] [--json OUT]` renders the simulated camera
(the demo's mount: 1.1 m, 40° down, the sensor model's noise) from the demo mission's capture
poses — a turn in `steps` headings at the start pose and at every survey spot, then the four
universal viewpoints (`radius_m` from each object, facing it; those inside a table or outside
the room are skipped) — runs the agent's `depth_scan` on every frame, integrates each scan into
an `OccupancyGrid` at the true pose (odometry drift is not modelled), and scores:

- **seen** cells: those holding a valid depth point of some frame (floor or surface up to the
  scan's max height), projected with the true pose;
- **occupied IoU**: truth occupied = walls (outside the floor), table footprints and object
  footprints; over the seen cells, a predicted occupied cell (p >= 0.65, the PGM's rule) is
  right when a truth cell is within one cell, a truth cell is found when a predicted one is
  within one cell; IoU = found / (truth + wrong predictions);
- **free coverage**: of the seen floor cells (floor points, no truth obstacle within one cell),
  the share the grid calls free (p <= 0.35).

The core (`score`, `truth_occupied`) is pure; `main` is the shell.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from edge_server.map.export import FREE_P, OCCUPIED_P
from edge_server.map.localisation import Pose2D
from edge_server.map.occupancy import DEFAULT_THICKNESS_M, OccupancyGrid, Scan

BoolA = npt.NDArray[np.bool_]
MOUNT_M_DEG = (1.1, 40.0)  # the demo's camera: height m, tilt deg (deploy/agent.toml)


def _mount() -> Any:
    from firmware_bridge.camera.base import Mount

    return Mount(MOUNT_M_DEG[0], math.radians(MOUNT_M_DEG[1]), 0.0)


@dataclass(frozen=True)
class GridScore:
    iou: float
    free_coverage: float
    seen_cells: int
    truth_occupied_seen: int
    predicted_occupied_seen: int
    false_occupied: int
    missed_occupied: int
    floor_seen: int
    floor_free: int
    floor_called_occupied: int


def _dilate(m: BoolA) -> BoolA:
    """3x3 dilation (one-cell tolerance)."""
    p = np.pad(m, 1)
    out = np.zeros_like(m)
    h, w = m.shape
    for dr in (0, 1, 2):
        for dc in (0, 1, 2):
            out |= p[dr : dr + h, dc : dc + w]
    return out


def cell_centres(grid: OccupancyGrid) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(X, Y) metres of every cell centre, arrays of the grid's shape ([row, col])."""
    h, w = grid.shape
    ox, oy = grid.origin
    res = grid.resolution_m
    xs = ox + (np.arange(w) + 0.5) * res
    ys = oy + (np.arange(h) + 0.5) * res
    x, y = np.meshgrid(xs, ys)
    return x, y


def truth_occupied(grid: OccupancyGrid, world: Any) -> BoolA:
    """Cells (the grid's shape) whose centre lies in a wall, a wall block's, a table's or an
    object's footprint."""
    return truth_at(*cell_centres(grid), world)


def truth_at(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64], world: Any) -> BoolA:
    """Whether each world-frame point (x, y) lies in a wall, a wall block's, a table's or an
    object's footprint."""
    hx, hy = world.size_x / 2, world.size_y / 2
    occ: BoolA = (np.abs(x) > hx) | (np.abs(y) > hy)  # walls (0.1 m thick) and beyond
    rects = [(t.x, t.y, t.yaw_rad, t.length, t.depth) for t in world.tables]
    rects += [(b.x, b.y, b.yaw_rad, b.length, b.thickness) for b in getattr(world, "walls", ())]
    for tx, ty, yaw, length, depth in rects:
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = c * (x - tx) + s * (y - ty), -s * (x - tx) + c * (y - ty)
        occ |= (np.abs(u) <= length / 2) & (np.abs(v) <= depth / 2)
    for o in world.truth():
        (cx, cy, _), (ex, ey, _) = o["position_m"], o["extents_m"]
        occ |= (np.abs(x - cx) <= ex / 2) & (np.abs(y - cy) <= ey / 2)
    return occ


def score(grid: OccupancyGrid, truth: BoolA, seen: BoolA, floor_seen: BoolA) -> GridScore:
    """Score the grid's classes against truth over the seen cells (see the module docstring)."""
    p = grid.probabilities()
    pred_occ, pred_free = p >= OCCUPIED_P, p <= FREE_P
    t_seen, p_seen = truth & seen, pred_occ & seen
    wrong = p_seen & ~_dilate(truth)
    missed = t_seen & ~_dilate(pred_occ)
    found = int(t_seen.sum() - missed.sum())
    denom = int(t_seen.sum() + wrong.sum())
    floor = floor_seen & ~_dilate(truth)
    return GridScore(
        iou=found / denom if denom else 1.0,
        free_coverage=float((floor & pred_free).sum() / max(1, int(floor.sum()))),
        seen_cells=int(seen.sum()),
        truth_occupied_seen=int(t_seen.sum()),
        predicted_occupied_seen=int(p_seen.sum()),
        false_occupied=int(wrong.sum()),
        missed_occupied=int(missed.sum()),
        floor_seen=int(floor.sum()),
        floor_free=int((floor & pred_free).sum()),
        floor_called_occupied=int((floor & pred_occ).sum()),
    )


def mission_poses(world: Any, steps: int = 8, radius_m: float = 1.3) -> list[tuple[float, ...]]:
    """The demo mission's capture poses in the world frame (x, y, heading rad): a turn at every
    survey spot (the demo's agent surveys its spots only, not the start), then the viewpoints."""
    out: list[tuple[float, ...]] = []
    for sx, sy in world.survey or [world.start[:2]]:
        out += [(sx, sy, 2 * math.pi * k / steps) for k in range(steps)]
    hx, hy = world.size_x / 2 - 0.3, world.size_y / 2 - 0.3
    for o in world.truth():
        cx, cy = o["footprint_m"]
        for k in range(4):
            a = math.pi / 2 * k
            x, y = cx + radius_m * math.cos(a), cy + radius_m * math.sin(a)
            inside_table = any(
                abs(x - t.x) < t.length / 2 + 0.3 and abs(y - t.y) < t.depth / 2 + 0.3
                for t in world.tables
            )
            if abs(x) < hx and abs(y) < hy and not inside_table:
                out.append((x, y, a + math.pi))
    return out


def render_views(
    world_name: str = "demo", poses: Sequence[tuple[float, ...]] | None = None, seed: int = 0
) -> tuple[Any, list[tuple[tuple[float, ...], Any]]]:
    """The world and its simulated frames at `poses` (default: the demo mission's)."""
    from firmware_bridge.sim.camera import SimulatedCamera
    from firmware_bridge.sim.world import load_world

    world = load_world(world_name)
    poses = list(poses if poses is not None else mission_poses(world))
    p0 = poses[0]
    cam = SimulatedCamera(world, (p0[0], p0[1], p0[2]), mount=_mount(), rate_hz=None, seed=seed)
    views = []
    for pose in poses:
        cam._pose = (pose[0], pose[1], pose[2])
        views.append((pose, cam.read()))
    return world, views


def evaluate_views(
    world: Any,
    views: Sequence[tuple[tuple[float, ...], Any]],
    thickness_m: float = DEFAULT_THICKNESS_M,
    floor_free: bool = True,
    column: bool = True,
) -> tuple[GridScore, OccupancyGrid]:
    """Scan every frame (the agent's `depth_scan`), integrate at the true pose, score."""
    from agent.config import ScanConfig
    from agent.scan import depth_scan

    cfg = ScanConfig(floor_free=floor_free)
    grid = OccupancyGrid(0.05, thickness_m=thickness_m)
    for pose, frame in views:
        s = depth_scan(frame, cfg)
        heights = () if s.heights is None or not column else tuple(float(h) for h in s.heights)
        extents = () if s.extents is None or not column else tuple(float(e) for e in s.extents)
        grid.integrate(
            Scan(Pose2D(*pose), 0.0, 0.0, s.angle_min, s.angle_increment, s.range_min,
                 s.range_max, tuple(float(r) for r in s.ranges),
                 s.sensor_z if column else 0.0, s.top_slope if column else 0.0, heights,
                 extents)
        )  # fmt: skip
    allp, floor_pts = seen_points(views, cfg.range_max_m, cfg.max_height_m, cfg.min_height_m)
    grid._ensure(allp.min(axis=0), allp.max(axis=0))
    seen = mark(grid, allp)
    floor_seen = mark(grid, floor_pts)
    return score(grid, truth_occupied(grid, world), seen, floor_seen), grid


def seen_points(
    views: Sequence[tuple[tuple[float, ...], Any]],
    range_max_m: float = 4.0,
    max_height_m: float = 1.8,
    floor_m: float = 0.05,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(every depth point up to the scan's range and height, the floor points) as (N, 2) x, y
    in the frame of the views' poses: what the camera saw."""
    from firmware_bridge.sim.scenes import camera_pose

    pts_all, floor_pts = [], []
    for pose, frame in views:
        z = frame.depth[::2, ::2].astype(np.float64)
        v, u = np.mgrid[0 : frame.depth.shape[0] : 2, 0 : frame.depth.shape[1] : 2]
        ok = np.isfinite(z) & (z > 0)
        i = frame.intrinsics
        pc = np.stack([(u[ok] - i.cx) / i.fx * z[ok], (v[ok] - i.cy) / i.fy * z[ok], z[ok]], 1)
        t = camera_pose((pose[0], pose[1], pose[2]), _mount())
        pw = pc @ t[:3, :3].T + t[:3, 3]
        near = np.hypot(*(pw[:, :2] - np.asarray(pose[:2])).T) <= range_max_m
        pw = pw[near & (pw[:, 2] <= max_height_m)]
        pts_all.append(pw[:, :2])
        floor_pts.append(pw[np.abs(pw[:, 2]) < floor_m, :2])
    return np.vstack(pts_all), np.vstack(floor_pts)


def evaluate(
    world_name: str = "demo",
    poses: Sequence[tuple[float, ...]] | None = None,
    seed: int = 0,
    thickness_m: float = DEFAULT_THICKNESS_M,
    floor_free: bool = True,
    column: bool = True,
) -> tuple[GridScore, OccupancyGrid, int]:
    """Render, scan, integrate, score; returns (score, grid, frames)."""
    world, views = render_views(world_name, poses, seed)
    sc, grid = evaluate_views(world, views, thickness_m, floor_free, column)
    return sc, grid, len(views)


def mark(grid: OccupancyGrid, xy: npt.NDArray[np.float64]) -> BoolA:
    """The grid's cells holding some of the points xy (N, 2)."""
    m = np.zeros(grid.shape, dtype=bool)
    rc = grid.cells(xy)
    h, w = grid.shape
    ok = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
    m[rc[ok, 0], rc[ok, 1]] = True
    return m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m edge_server.eval.grid", description=__doc__)
    ap.add_argument("--world", default="demo")
    ap.add_argument("--seeds", type=int, default=5, help="sensor-noise seeds (one run each)")
    ap.add_argument("--thickness", type=float, default=DEFAULT_THICKNESS_M, help="obstacle depth m")
    ap.add_argument("--no-floor-free", action="store_true", help="the old scan: floor bins = 0")
    ap.add_argument(
        "--no-column",
        action="store_true",
        help="the 2D grid before the column model: scans without heights",
    )
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--pgm", type=Path, help="write the last run's grid as a PGM here")
    args = ap.parse_args(argv)
    runs = []
    grid = None
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        sc, grid, n = evaluate(
            args.world, seed=seed, thickness_m=args.thickness,
            floor_free=not args.no_floor_free, column=not args.no_column,
        )  # fmt: skip
        runs.append({"seed": seed, "frames": n, "seconds": round(time.perf_counter() - t0, 2),
                     **{k: (round(v, 4) if isinstance(v, float) else v)
                        for k, v in sc.__dict__.items()}})  # fmt: skip
        print(f"seed {seed}: IoU {sc.iou:.3f}, free {sc.free_coverage:.3f} ({n} frames)")
    ious = [r["iou"] for r in runs]
    free = [r["free_coverage"] for r in runs]
    doc = {
        "command": "python -m edge_server.eval.grid " + " ".join(argv or sys.argv[1:]),
        "world": args.world,
        "thickness_m": args.thickness,
        "floor_free": not args.no_floor_free,
        "column": not args.no_column,
        "iou": {"min": min(ious), "median": float(np.median(ious)), "max": max(ious)},
        "free_coverage": {"min": min(free), "median": float(np.median(free)), "max": max(free)},
        "runs": runs,
    }
    print(json.dumps({k: doc[k] for k in ("iou", "free_coverage")}))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    if args.pgm and grid is not None:
        import cv2

        from edge_server.map.export import trinary

        cv2.imwrite(str(args.pgm), trinary(grid))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
