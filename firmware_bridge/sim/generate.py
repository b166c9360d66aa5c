"""Seeded room generator: a world file (the `firmware_bridge.sim.world` TOML format) per seed.

    python -m firmware_bridge.sim.generate SEED [-o FILE]      # writes FILE (default stdout)

One seed, one room, on any machine (numpy's PCG64 seeded by the seed; meshes are seeded too):
- **room**: rectangular, each side uniform in [5, 9] m; with probability 0.4 L-shaped (a corner
  cut out by a full-height wall block of 30-45 % of each side);
- **tables**: 0-3, from four real sizes (desk, dining, coffee, side table), against a wall or
  free-standing, ≥ 0.6 m from each other and the wall block;
- **objects**: 6-15. Known classes (the mission cloud's) as held-out instances only —
  instances that neither the mission cloud (models/recognition/model_card.json
  `data.split.held_out`) nor the public-cloud simulator (models/cloud_sim_recogniser.json
  `training.train_instances`) was trained on, `HELD_OUT` below, checked against both files by
  tests/firmware_bridge/test_sim_generate.py; unfamiliar classes (teddy, bunny: the catalog's
  own, the instances the public-cloud simulator holds out; the open-set evaluation universe
  (edge_server/eval/openset_universe.py) is not touched — its teddy/bunny are built by its own
  instance rule and nothing is tuned on mission worlds); "other" distractors (random_urdfs
  924-929, held out by the mission cloud, never rendered by the simulator's training);
  mix ≈ 60 % known, 20 % unfamiliar, 20 % other; up to 3 per low table (coffee and side
  tables, ≤ 0.5 m: the robot's camera, 1.1 m high and 40° down, sees a 0.72 m desk top only
  nearer than its 1.0 m pass-through) with 0.05 m margins, the rest on the floor;
- **clearance**: a floor object keeps a gap (footprint edge to wall, table, block or another
  object's footprint) ≥ 0.6 m, except `tight` ones (marked by a comment in the file): 20 % of all
  objects (rounded) stand 0.15-0.4 m from the nearest wall, block, table or floor object (placed
  last, so a tight object's neighbour may be an ordinary floor object, whose nearest gap then is
  the tight one's);
- **start**: a free spot ≥ 0.6 m from everything, random heading. No survey spots: the robot
  explores.

The placement is rejection sampling with bounded attempts; a seed that cannot be filled is
re-drawn deterministically (sub-seed), so every seed gives a world.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim.meshes import get_class
from firmware_bridge.sim.world import World, parse_world

#: instances the generator may place: held out by the mission cloud AND not in the public-cloud
#: simulator's training instances (see the module doc; checked by a test against both files)
HELD_OUT: dict[str, tuple[int, ...]] = {
    "mug": (9, 10, 11), "bottle": (9, 10, 11), "bowl": (9, 10, 11), "can": (9, 10, 11),
    "box": (9, 10, 11), "book": (9, 10, 11), "jenga": (9, 10, 11), "duck": (5, 6, 7),
    "ball": (6, 7), "toy_brick": (6, 7), "tray": (6, 7),
}  # fmt: skip
UNFAMILIAR: dict[str, tuple[int, ...]] = {"teddy": (0, 1, 2, 3, 6, 7), "bunny": (0, 6, 7)}
OTHER: tuple[int, ...] = (924, 925, 926, 927, 928, 929)
#: (name, length, depth, height) m
TABLES = (("desk", 1.4, 0.6, 0.72), ("dining", 1.2, 0.8, 0.75), ("coffee", 1.0, 0.5, 0.45),
          ("side", 0.6, 0.6, 0.5))  # fmt: skip
CLEAR_M = 0.6  # the ordinary gap of a floor object (a 0.34 m robot passes)
TIGHT_M = (0.15, 0.4)
TIGHT_SHARE = 0.2
ROOM_SIDE_M = (5.0, 9.0)
#: objects go on tables at most this high: the paper's camera (1.1 m, 40° down) sees a 0.72 m
#: desk top only nearer than its 1.0 m pass-through (docs/simulation.md)
LOW_TABLE_M = 0.5


@dataclass(frozen=True)
class _Rect:
    x: float
    y: float
    yaw: float
    hl: float
    hd: float

    def gap(self, px: float, py: float, r: float) -> float:
        """Gap between a disc (px, py, r) and this rectangle (negative: overlap)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        lx, ly = c * (px - self.x) + s * (py - self.y), -s * (px - self.x) + c * (py - self.y)
        dx, dy = max(abs(lx) - self.hl, 0.0), max(abs(ly) - self.hd, 0.0)
        if dx == 0.0 and dy == 0.0:
            return -r - min(self.hl - abs(lx), self.hd - abs(ly))
        return math.hypot(dx, dy) - r


@dataclass
class _Layout:
    hx: float
    hy: float
    rects: list[_Rect]  # tables and wall blocks
    discs: list[tuple[float, float, float]]  # floor objects: x, y, footprint radius

    def wall_gap(self, x: float, y: float, r: float) -> float:
        return min(self.hx - abs(x), self.hy - abs(y)) - r

    def gaps(self, x: float, y: float, r: float) -> tuple[float, float]:
        """(gap to the room's walls and blocks, gap to tables and objects)."""
        g_wall = self.wall_gap(x, y, r)
        g_obj = math.inf
        for i, q in enumerate(self.rects):
            g = q.gap(x, y, r)
            if i < self.n_blocks:
                g_wall = min(g_wall, g)
            else:
                g_obj = min(g_obj, g)
        for cx, cy, cr in self.discs:
            g_obj = min(g_obj, math.hypot(x - cx, y - cy) - r - cr)
        return g_wall, g_obj

    n_blocks: int = 0


def footprint_radius(cls: str, instance: int) -> float:
    """The object's footprint circle radius (m), as the emulated bumper sees it."""
    e = get_class(cls).make(instance).extents
    return float(math.hypot(e[0], e[1]) / 2)


def _pick_objects(rng: np.random.Generator, n: int) -> list[tuple[str, int]]:
    n_unf = max(1, round(0.2 * n))
    n_oth = max(1, round(0.2 * n))
    kinds = ["unfamiliar"] * n_unf + ["other"] * n_oth + ["known"] * (n - n_unf - n_oth)
    rng.shuffle(kinds)
    out: list[tuple[str, int]] = []
    used: set[tuple[str, int]] = set()
    for k in kinds:
        for _ in range(50):
            if k == "known":
                cls = str(rng.choice(sorted(HELD_OUT)))
                inst = int(rng.choice(HELD_OUT[cls]))
            elif k == "unfamiliar":
                cls = str(rng.choice(sorted(UNFAMILIAR)))
                inst = int(rng.choice(UNFAMILIAR[cls]))
            else:
                cls, inst = "other", int(rng.choice(OTHER))
            if (cls, inst) not in used:
                break
        used.add((cls, inst))
        out.append((cls, inst))
    return out


def _try(seed: int, attempt: int) -> str | None:
    rng = np.random.default_rng([seed, attempt])
    sx = float(np.round(rng.uniform(*ROOM_SIDE_M), 2))
    sy = float(np.round(rng.uniform(*ROOM_SIDE_M), 2))
    hx, hy = sx / 2, sy / 2
    lay = _Layout(hx, hy, [], [])
    lines = [f'name = "gen-{seed}"', f"seed = {seed}", "", "[room]",
             f"size_m = [{sx}, {sy}]", "wall_height_m = 2.5", ""]  # fmt: skip
    shape = "rectangle"
    walls: list[str] = []
    if rng.random() < 0.4:  # L-shaped: cut out one corner
        shape = "L"
        bl, bt = sx * rng.uniform(0.3, 0.45), sy * rng.uniform(0.3, 0.45)
        qx, qy = rng.choice([-1.0, 1.0]), rng.choice([-1.0, 1.0])
        bx, by = qx * (hx - bl / 2), qy * (hy - bt / 2)
        lay.rects.append(_Rect(bx, by, 0.0, bl / 2, bt / 2))
        lay.n_blocks = 1
        walls += ["[[walls]]", f"position_m = [{bx:.3f}, {by:.3f}]", "yaw_deg = 0.0",
                  f"size_m = [{bl:.3f}, {bt:.3f}]", ""]  # fmt: skip
    tables: list[tuple[str, float]] = []  # name, height
    tlines: list[str] = []
    for k in range(int(rng.integers(0, 4))):
        name, tl, td, th = TABLES[int(rng.integers(len(TABLES)))]
        for _ in range(200):
            yaw = float(rng.choice([0.0, 90.0]))
            hl, hd = (tl / 2, td / 2) if yaw == 0.0 else (td / 2, tl / 2)
            if rng.random() < 0.6:  # against a wall (0.02 m off it)
                side = int(rng.integers(4))
                x = float(rng.uniform(-hx + hl, hx - hl))
                y = float(rng.uniform(-hy + hd, hy - hd))
                if side == 0:
                    x = hx - hl - 0.02
                elif side == 1:
                    x = -hx + hl + 0.02
                elif side == 2:
                    y = hy - hd - 0.02
                else:
                    y = -hy + hd + 0.02
            else:
                x = float(rng.uniform(-hx + hl + CLEAR_M, hx - hl - CLEAR_M))
                y = float(rng.uniform(-hy + hd + CLEAR_M, hy - hd - CLEAR_M))
            r = math.hypot(hl, hd)
            if all(q.gap(x, y, r) >= CLEAR_M for q in lay.rects):
                lay.rects.append(_Rect(x, y, 0.0, hl, hd))
                tname = f"{name}{k}"
                tables.append((tname, th))
                tlines += ["[[tables]]", f'name = "{tname}"', f"position_m = [{x:.3f}, {y:.3f}]",
                           f"yaw_deg = {yaw}", f"size_m = [{tl}, {td}, {th}]", ""]  # fmt: skip
                break
    n = int(rng.integers(6, 16))
    picks = _pick_objects(rng, n)
    n_tight = round(TIGHT_SHARE * n)
    # up to 3 objects per table, the rest on the floor; tight ones among the floor objects
    per_table: dict[int, int] = {}
    on: list[int] = []  # -1 floor, else the table's rect index
    for _ in picks:
        t = -1
        low = [k for k, (_, th) in enumerate(tables) if th <= LOW_TABLE_M]
        if low and rng.random() < 0.25:
            k = int(rng.choice(low))
            if per_table.get(k, 0) < 3:
                t = k
                per_table[k] = per_table.get(k, 0) + 1
        on.append(t)
    floor_idx = [i for i, t in enumerate(on) if t < 0]
    if len(floor_idx) < n_tight:
        return None
    tight = set(int(i) for i in rng.choice(floor_idx, size=n_tight, replace=False))
    objs: dict[int, list[str]] = {}
    placed_on_table: dict[int, list[tuple[float, float, float]]] = {}
    # tight ones last, so that they can stand near a floor object placed before them
    for i in sorted(range(n), key=lambda j: j in tight):
        cls, inst = picks[i]
        r = footprint_radius(cls, inst)
        yaw = float(np.round(rng.uniform(0, 360), 1))
        ok = False
        x = y = 0.0
        if on[i] >= 0:
            q = lay.rects[lay.n_blocks + on[i]]
            near = placed_on_table.setdefault(on[i], [])
            for _ in range(200 if q.hl - r - 0.05 > 0 and q.hd - r - 0.05 > 0 else 0):
                x = float(rng.uniform(q.x - q.hl + r + 0.05, q.x + q.hl - r - 0.05))
                y = float(rng.uniform(q.y - q.hd + r + 0.05, q.y + q.hd - r - 0.05))
                if all(math.hypot(x - a, y - b) >= r + c + 0.08 for a, b, c in near):
                    near.append((x, y, r))
                    ok = True
                    break
            if not ok:  # the table is full: the floor instead
                on[i] = -1
        if on[i] < 0:
            for _ in range(4000):
                x = float(rng.uniform(-hx + r, hx - r))
                y = float(rng.uniform(-hy + r, hy - r))
                g = min(lay.gaps(x, y, r))
                if (TIGHT_M[0] <= g <= TIGHT_M[1]) if i in tight else g >= CLEAR_M:
                    ok = True
                    break
            if not ok:
                return None
            lay.discs.append((x, y, r))
        o = ["[[objects]]", f"id = {i + 1}", f'class = "{cls}"', f"instance = {inst}",
             f"position_m = [{x:.3f}, {y:.3f}]", f"yaw_deg = {yaw}"]  # fmt: skip
        if on[i] >= 0:
            o.append(f'on = "{tables[on[i]][0]}"')
        if i in tight:
            o.append("# tight: 0.15-0.4 m from a wall or another object")
        objs[i] = [*o, ""]
    olines = [line for i in sorted(objs) for line in objs[i]]
    for _ in range(2000):
        x, y = float(rng.uniform(-hx + 0.6, hx - 0.6)), float(rng.uniform(-hy + 0.6, hy - 0.6))
        if min(lay.gaps(x, y, 0.17)) >= CLEAR_M:
            th = float(np.round(rng.uniform(-180, 180), 1))
            start = ["[start]", f"pose = [{x:.3f}, {y:.3f}, {th}]", ""]
            break
    else:
        return None
    head = [f"# generated by firmware_bridge.sim.generate (seed {seed}, attempt {attempt}): "
            f"{shape} room, {len(tables)} tables, {n} objects ({n_tight} tight)"]  # fmt: skip
    return "\n".join(head + lines + start + walls + tlines + olines)


def generate_text(seed: int) -> str:
    """The world file (TOML text) of `seed` (deterministic)."""
    if not 0 <= seed < 2**32:
        raise WorldFileError(f"generator seed must be in [0, 2^32), got {seed}")
    for attempt in range(100):
        text = _try(seed, attempt)
        if text is not None:
            return text
    raise WorldFileError(f"seed {seed}: no room could be filled in 100 attempts")


def generate(seed: int) -> World:
    """The generated world of `seed`, parsed like any world file."""
    import tomllib

    return parse_world(tomllib.loads(generate_text(seed)), where=f"generated:{seed}")


def write_world(seed: int, path: Path) -> Path:
    """Write the generated world file of `seed` to `path` (parents created); returns it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(generate_text(seed) + "\n", encoding="utf-8")
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_bridge.sim.generate",
                                 description=__doc__.split("\n")[0])  # fmt: skip
    ap.add_argument("seed", type=int)
    ap.add_argument("-o", "--out", type=Path, default=None, help="world file to write")
    args = ap.parse_args(argv)
    try:
        if args.out is None:
            sys.stdout.write(generate_text(args.seed) + "\n")
        else:
            print(write_world(args.seed, args.out))
    except WorldFileError as exc:
        print(f"generate: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
