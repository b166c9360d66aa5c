"""World files: a room (floor, walls), tables, and labelled objects at known poses (TOML or JSON).

World frame: x east, y north, z up, metres, origin at the room centre; yaw counter-clockwise
from +x.

    name = "demo"
    seed = 7                       # appearance (colours/stripes) of every body
    [room]
    size_m = [10.0, 10.0]          # floor spans ±size/2
    wall_height_m = 2.5
    [start]
    pose = [0.0, 0.0, 0.0]         # robot start: x m, y m, heading deg
    [survey]
    points_m = [[-1.8, 0.4]]       # optional: free spots from which turning in place sees all
    [[walls]]                      # optional: interior wall blocks (full height), e.g. the
    position_m = [3.0, 3.0]        #   corner of an L-shaped room; centre of the block
    yaw_deg = 0.0
    size_m = [4.0, 4.0]            # length (along yaw), thickness
    [[tables]]
    name = "desk"
    position_m = [3.5, 4.0]
    yaw_deg = 0.0
    size_m = [1.2, 0.6, 0.72]      # length, depth, height
    [[objects]]
    id = 1                         # instance id in rendered frames, ≥ 1, unique
    class = "mug"                  # a class of firmware_bridge.sim.meshes.catalog()
    instance = 3                   # which instance of the class
    position_m = [1.0, -2.0]       # footprint centre
    yaw_deg = 30.0
    on = "floor"                   # or a table name
    label = "mug"                  # optional; defaults to the class
    [[objects]]                    # a user's mesh instead of a catalog class
    id = 2
    mesh = "meshes/dumbbell.obj"   # relative to this world file (OBJ/PLY/STL/OFF/GLB/glTF)
    label = "dumbbell"             # required with mesh: the true label
    scale = 1.0                    # optional factor after units (default 1)
    units = "mm"                   # optional: m | cm | mm (default: detected, user_mesh.py)
    up = "y"                       # optional: the file's up axis (default z; glTF y)
    position_m = [2.0, 1.0]
"""

from __future__ import annotations

import functools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim.mesh import Mesh, box, merge, pose_matrix
from firmware_bridge.sim.meshes import get_class
from firmware_bridge.sim.render import Body, Renderer, Room, random_appearance
from firmware_bridge.sim.sensor import SensorModel

WORLDS_DIR = Path(__file__).resolve().parent.parent / "worlds"


@dataclass(frozen=True)
class Table:
    name: str
    x: float
    y: float
    yaw_rad: float
    length: float
    depth: float
    height: float


@dataclass(frozen=True)
class Wall:
    """An interior wall block from the floor to the room's wall height (centre, yaw, metres)."""

    x: float
    y: float
    yaw_rad: float
    length: float
    thickness: float


@dataclass(frozen=True)
class Placement:
    id: int
    cls: str
    instance: int
    x: float
    y: float
    yaw_rad: float
    on: str
    label: str
    mesh: str = ""  # absolute path of a user's mesh file ("" = the catalog class `cls`)
    scale: float = 1.0
    units: str | None = None
    up: str | None = None

    @property
    def kind(self) -> str:
        """The catalog class's kind, or "user" for a mesh file."""
        return "user" if self.mesh else get_class(self.cls).kind


@functools.lru_cache(maxsize=32)
def _user_mesh(path: str, units: str | None, up: str | None, scale: float) -> Mesh:
    from firmware_bridge.sim.user_mesh import load_user_mesh

    return load_user_mesh(path, units, up, scale).mesh


@dataclass(frozen=True)
class World:
    name: str
    seed: int
    size_x: float
    size_y: float
    wall_height: float
    start: tuple[float, float, float]  # x m, y m, heading rad
    tables: tuple[Table, ...]
    objects: tuple[Placement, ...]
    survey: tuple[tuple[float, float], ...] = ()  # free spots from which a turn sees every object
    walls: tuple[Wall, ...] = ()  # interior wall blocks (an L-shaped room's cut-out corner)

    def support_height(self, on: str) -> float:
        if on == "floor":
            return 0.0
        for t in self.tables:
            if t.name == on:
                return t.height
        raise WorldFileError(f"object placed on unknown support {on!r}")

    def object_mesh(self, p: Placement) -> Mesh:
        """The object's mesh in the world frame."""
        if p.mesh:
            m = _user_mesh(p.mesh, p.units, p.up, p.scale)
        else:
            m = get_class(p.cls).make(p.instance)
        return m.transformed(pose_matrix(p.x, p.y, self.support_height(p.on), p.yaw_rad))

    def truth(self) -> list[dict[str, Any]]:
        """Ground truth for scoring maps: id, label, class kind, centre (x, y, z) m, size (m)."""
        out = []
        for p in self.objects:
            m = self.object_mesh(p)
            b = m.bounds
            c = (b[0] + b[1]) / 2
            out.append(
                {
                    "id": p.id,
                    "label": p.label,
                    "class": p.cls,
                    "kind": p.kind,
                    "known": p.kind == "known",
                    **({"mesh": p.mesh} if p.mesh else {}),
                    "instance": p.instance,
                    "position_m": [round(float(v), 4) for v in c],
                    "footprint_m": [p.x, p.y],
                    "extents_m": [round(float(v), 4) for v in m.extents],
                }
            )
        return out

    def labels(self) -> dict[int, str]:
        return {p.id: p.label for p in self.objects}


def _table_mesh(t: Table) -> Mesh:
    top = box(t.length, t.depth, 0.03).translated((0.0, 0.0, t.height - 0.03))
    legs = [
        box(0.05, 0.05, t.height - 0.03).translated(
            (sx * (t.length / 2 - 0.05), sy * (t.depth / 2 - 0.05), 0.0)
        )
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return merge([top, *legs]).transformed(pose_matrix(t.x, t.y, 0.0, t.yaw_rad))


def structure_meshes(w: World) -> list[Mesh]:
    """Floor, four walls (0.1 m thick, outside the floor area) and the tables, world frame."""
    hx, hy, wh = w.size_x / 2, w.size_y / 2, w.wall_height
    floor = Mesh(
        np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=np.float64),
        np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32),
    )
    walls = [
        box(w.size_x + 0.2, 0.1, wh).translated((0.0, hy + 0.05, 0.0)),
        box(w.size_x + 0.2, 0.1, wh).translated((0.0, -hy - 0.05, 0.0)),
        box(0.1, w.size_y, wh).translated((hx + 0.05, 0.0, 0.0)),
        box(0.1, w.size_y, wh).translated((-hx - 0.05, 0.0, 0.0)),
    ]
    blocks = [
        box(b.length, b.thickness, wh).transformed(pose_matrix(b.x, b.y, 0.0, b.yaw_rad))
        for b in w.walls
    ]
    return [floor, *walls, *(_table_mesh(t) for t in w.tables), *blocks]


def bodies(w: World, appearance_seed: int | None = None) -> list[Body]:
    """Everything to render: structure (instance 0) then the objects (their ids)."""
    rng = np.random.default_rng(w.seed if appearance_seed is None else appearance_seed)
    out: list[Body] = []
    for m in structure_meshes(w):
        grey = float(rng.uniform(0.45, 0.8))
        tint = rng.uniform(-0.08, 0.08, 3)
        c = tuple(float(v) for v in np.clip(grey + tint, 0, 1))
        out.append(Body(m, 0, (c[0], c[1], c[2]), (c[0], c[1], c[2])))
    for p in w.objects:
        a, b, k, ph = random_appearance(rng)
        out.append(Body(w.object_mesh(p), p.id, a, b, k, ph))
    return out


def room_of(w: World) -> Room:
    """The room's floor and walls as `bodies(w)` orders them (bodies 0..4), for the renderer's
    analytic path."""
    return Room(w.size_x / 2, w.size_y / 2, w.wall_height, (0, 1, 2, 3, 4))


def renderer_for(
    w: World,
    model: SensorModel | None = None,
    threads: int = 0,
    appearance_seed: int | None = None,
) -> Renderer:
    """A renderer of the whole world (room walls and floor analytic, the rest ray cast)."""
    return Renderer(bodies(w, appearance_seed), model, threads=threads, room=room_of(w))


def _section(
    doc: dict[str, Any], key: str, kind: type[dict[str, Any]] | type[list[Any]], where: str
) -> Any:
    """doc[key] if present (default: empty), checked to be a table (dict) or array of tables."""
    v: Any = doc.get(key, kind())
    if not isinstance(v, kind) or (isinstance(v, list) and not all(isinstance(e, dict) for e in v)):
        want = "a table" if kind is dict else "an array of tables"
        raise WorldFileError(f"{where}: [{key}] must be {want}, got {v!r}"[:200])
    return v


def _num(d: dict[str, Any], key: str, n: int, where: str) -> list[float]:
    if not isinstance(d, dict):
        raise WorldFileError(f"{where}: expected a table holding {key}, got {d!r}"[:200])
    v = d.get(key)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, int | float) for x in v):
        raise WorldFileError(f"{where}: {key} must be a list of {n} numbers, got {v!r}")
    out = [float(x) for x in v]
    if not all(math.isfinite(x) for x in out):
        raise WorldFileError(f"{where}: {key} must be finite")
    return out


def _mesh_object(o: dict[str, Any], ow: str, base_dir: Path | None) -> dict[str, Any]:
    """The mesh-file fields of an object table (`mesh`, `label`, `scale`, `units`, `up`),
    the file loaded once to check it (WorldFileError naming the object otherwise)."""
    from firmware_bridge.sim.user_mesh import UNITS, UP_AXES, load_user_mesh

    if "class" in o:
        raise WorldFileError(f"{ow}: give either class or mesh, not both")
    if not isinstance(o["mesh"], str) or not o["mesh"]:
        raise WorldFileError(f"{ow}: mesh must be a file path")
    if not isinstance(o.get("label"), str) or not o["label"]:
        raise WorldFileError(f"{ow}: an object with a mesh needs its label")
    path = Path(o["mesh"])
    if not path.is_absolute():
        path = (base_dir or Path.cwd()) / path
    scale = o.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
        raise WorldFileError(f"{ow}: scale must be a number > 0, got {scale!r}")
    units, up = o.get("units"), o.get("up")
    if units is not None and units not in UNITS:
        raise WorldFileError(f"{ow}: units must be one of {sorted(UNITS)}, got {units!r}")
    if up is not None and up not in UP_AXES:
        raise WorldFileError(f"{ow}: up must be one of {UP_AXES}, got {up!r}")
    try:
        load_user_mesh(path, units, up, float(scale))
    except WorldFileError as exc:
        raise WorldFileError(f"{ow}: {exc}") from exc
    return {"mesh": str(path.resolve()), "scale": float(scale), "units": units, "up": up}


def parse_world(doc: dict[str, Any], where: str = "world", base_dir: Path | None = None) -> World:
    """Validate a parsed TOML/JSON document into a `World`; relative mesh paths are resolved
    against `base_dir` (the world file's folder)."""
    if not isinstance(doc, dict):
        raise WorldFileError(f"{where}: top level must be a table/object")
    try:
        seed = doc.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool):
            raise WorldFileError(f"{where}: seed must be an integer, got {seed!r}"[:200])
        room = _section(doc, "room", dict, where)
        sx, sy = _num(room, "size_m", 2, f"{where} [room]")
        wh = float(room.get("wall_height_m", 2.5))
        if not (1.0 <= sx <= 100 and 1.0 <= sy <= 100 and 0.5 <= wh <= 10):
            raise WorldFileError(f"{where}: room size {sx}x{sy} m, walls {wh} m out of range")
        start = _section(doc, "start", dict, where) or {"pose": [0.0, 0.0, 0.0]}
        st = _num(start, "pose", 3, f"{where} [start]")
        tables = []
        for i, t in enumerate(_section(doc, "tables", list, where)):
            tw = f"{where} tables[{i}]"
            tx, ty = _num(t, "position_m", 2, tw)
            tl, td, th = _num(t, "size_m", 3, tw)
            if not (0.1 <= tl <= 5 and 0.1 <= td <= 5 and 0.1 <= th <= 2):
                raise WorldFileError(f"{tw}: size {tl}x{td}x{th} m out of range")
            yaw = math.radians(float(t.get("yaw_deg", 0.0)))
            tables.append(Table(str(t["name"]), tx, ty, yaw, tl, td, th))
        blocks = []
        for i, b in enumerate(_section(doc, "walls", list, where)):
            bw = f"{where} walls[{i}]"
            bx, by = _num(b, "position_m", 2, bw)
            bl, bt = _num(b, "size_m", 2, bw)
            if not (0.05 <= bl <= 100 and 0.05 <= bt <= 100):
                raise WorldFileError(f"{bw}: size {bl}x{bt} m out of range")
            blocks.append(Wall(bx, by, math.radians(float(b.get("yaw_deg", 0.0))), bl, bt))
        objs = []
        for i, o in enumerate(_section(doc, "objects", list, where)):
            ow = f"{where} objects[{i}]"
            ox, oy = _num(o, "position_m", 2, ow)
            oid = o.get("id")
            if not isinstance(oid, int) or not 1 <= oid <= 2**31 - 1:
                raise WorldFileError(f"{ow}: id must be an integer ≥ 1, got {oid!r}")
            extra: dict[str, Any] = {}
            if "mesh" in o:
                extra = _mesh_object(o, ow, base_dir)
                cls = "mesh"
            else:
                cls = str(o["class"])
                get_class(cls)
            inst = o.get("instance", 0)
            if not isinstance(inst, int) or inst < 0:
                raise WorldFileError(f"{ow}: instance must be an integer ≥ 0, got {inst!r}")
            if abs(ox) > sx / 2 or abs(oy) > sy / 2:
                raise WorldFileError(f"{ow}: position ({ox}, {oy}) is outside the room")
            yaw = math.radians(float(o.get("yaw_deg", 0.0)))
            on = str(o.get("on", "floor"))
            objs.append(
                Placement(oid, cls, inst, ox, oy, yaw, on, str(o.get("label", cls)), **extra)
            )
    except KeyError as exc:
        raise WorldFileError(f"{where}: missing key {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise WorldFileError(f"{where}: {exc}") from exc
    survey = tuple(
        (float(a), float(b))
        for a, b in (
            _num({"p": q}, "p", 2, f"{where} [survey]") for q in _survey_points(doc, where)
        )
    )
    ids = [p.id for p in objs]
    if len(set(ids)) != len(ids):
        raise WorldFileError(f"{where}: object ids are not unique: {ids}")
    w = World(
        name=str(doc.get("name", where)),
        seed=seed,
        size_x=sx,
        size_y=sy,
        wall_height=wh,
        start=(st[0], st[1], math.radians(st[2])),
        tables=tuple(tables),
        objects=tuple(objs),
        survey=survey,
        walls=tuple(blocks),
    )
    for p in objs:
        w.support_height(p.on)
    return w


def _survey_points(doc: dict[str, Any], where: str) -> list[Any]:
    pts = _section(doc, "survey", dict, where).get("points_m", [])
    if not isinstance(pts, list):
        raise WorldFileError(f"{where}: [survey] points_m must be a list of [x, y]")
    return pts


def load_world(path_or_name: str | Path) -> World:
    """Load a world file (.toml or .json), or a shipped world by name ("demo", ...)."""
    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        p = WORLDS_DIR / f"{path_or_name}.toml"
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldFileError(f"cannot read world file {p}: {exc}") from exc
    try:
        doc = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise WorldFileError(f"{p}: not valid {p.suffix[1:] or 'toml'}: {exc}") from exc
    if not isinstance(doc, dict):
        raise WorldFileError(f"{p}: top level must be a table/object")
    return parse_world(doc, where=str(p), base_dir=p.resolve().parent)


def shipped_worlds() -> list[str]:
    return sorted(q.stem for q in WORLDS_DIR.glob("*.toml"))


if __name__ == "__main__":
    from firmware_bridge.sim.truth import main

    raise SystemExit(main())
