"""A folder of a user's classes: one sub-folder per class (its name is the label), meshes inside.

    meshes/
      dumbbell/                 # label "dumbbell"
        a.obj  b.stl  c.glb ... # OBJ, PLY, STL, OFF, GLB/glTF (firmware_bridge.sim.user_mesh)
        class.toml              # optional, see below
      kettle/ ...

`class.toml` (every key optional):

    units = "mm"          # the files' unit (m | cm | mm); default: --units, else detected
    up = "y"              # the files' up axis (z | y | x | -z | -y | -x); default z (glTF: y)
    size_m = 0.3          # rescale every mesh so its largest extent is this (metres)
    [[instances]]         # training instances per mesh (default: one, scale 1)
    scale = 1.0           # uniform factor after size_m
    stretch = [1.0, 1.0, 1.2]   # per-axis factor (x, y, z after the up axis)

Every problem (a folder without meshes, an unreadable/empty/far too large or small mesh, a bad
class.toml, a label that is not a name) is one line in the `TrainingError`, all found at once;
nothing is rendered or written when there is any.
"""

from __future__ import annotations

import hashlib
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edge_server.errors import TrainingError

LABEL_RE = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,39}$")
CLASS_KEYS = {"units", "up", "size_m", "instances"}
INSTANCE_KEYS = {"scale", "stretch"}


@dataclass(frozen=True)
class Instance:
    scale: float = 1.0
    stretch: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class ClassSpec:
    """What a class folder asks for (class.toml merged with the command line)."""

    label: str
    folder: Path
    units: str | None
    up: str | None
    size_m: float | None
    instances: tuple[Instance, ...]


@dataclass(frozen=True)
class MeshItem:
    """One mesh file × one instance of it: what gets rendered. `key` names its cached views
    (the file's content hash and every parameter that changes the rendered geometry)."""

    label: str
    path: Path
    sha256: str
    instance: int
    spec: ClassSpec

    @property
    def key(self) -> str:
        inst = self.spec.instances[self.instance]
        h = hashlib.sha256(
            f"{self.sha256}|{self.spec.units}|{self.spec.up}|{self.spec.size_m}|"
            f"{inst.scale}|{inst.stretch}".encode()
        )
        return h.hexdigest()[:24]

    def load(self) -> Any:
        """The normalised mesh (firmware_bridge.sim.user_mesh.Loaded)."""
        from firmware_bridge.sim.user_mesh import load_user_mesh

        inst = self.spec.instances[self.instance]
        return load_user_mesh(
            self.path, self.spec.units, self.spec.up, inst.scale, inst.stretch, self.spec.size_m
        )


def _num(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not float(v) > 0:
        raise ValueError(f"{what} must be a number > 0, got {v!r}")
    return float(v)


def read_spec(folder: Path, units: str | None) -> ClassSpec:
    """The class folder's spec (ValueError naming the problem)."""
    from firmware_bridge.sim.user_mesh import UNITS, UP_AXES

    doc: dict[str, Any] = {}
    toml = folder / "class.toml"
    if toml.is_file():
        try:
            doc = tomllib.loads(toml.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{toml}: {exc}") from exc
        extra = set(doc) - CLASS_KEYS
        if extra:
            raise ValueError(f"{toml}: unknown keys {sorted(extra)} (have {sorted(CLASS_KEYS)})")
    u = doc.get("units", units)
    if u is not None and u not in UNITS:
        raise ValueError(f"{toml}: units must be one of {sorted(UNITS)}, got {u!r}")
    up = doc.get("up")
    if up is not None and up not in UP_AXES:
        raise ValueError(f"{toml}: up must be one of {UP_AXES}, got {up!r}")
    size = _num(doc["size_m"], f"{toml}: size_m") if "size_m" in doc else None
    insts: list[Instance] = []
    raw = doc.get("instances", [{}])
    if not isinstance(raw, list) or not raw or not all(isinstance(i, dict) for i in raw):
        raise ValueError(f"{toml}: [[instances]] must be a non-empty array of tables")
    for i, d in enumerate(raw):
        extra = set(d) - INSTANCE_KEYS
        if extra:
            raise ValueError(f"{toml}: instances[{i}]: unknown keys {sorted(extra)}")
        st = d.get("stretch", [1.0, 1.0, 1.0])
        if not isinstance(st, list) or len(st) != 3:
            raise ValueError(f"{toml}: instances[{i}].stretch must be 3 numbers")
        s3 = tuple(_num(x, f"{toml}: instances[{i}].stretch") for x in st)
        insts.append(Instance(_num(d.get("scale", 1.0), f"{toml}: instances[{i}].scale"),
                              (s3[0], s3[1], s3[2])))  # fmt: skip
    return ClassSpec(folder.name, folder, u, up, size, tuple(insts))


def scan(root: Path, units: str | None = None) -> list[MeshItem]:
    """Every mesh × instance under `root`'s class folders, each loaded once to check it.
    Raises `TrainingError` listing every problem (one line each)."""
    from firmware_bridge.errors import WorldFileError
    from firmware_bridge.sim.user_mesh import MESH_SUFFIXES

    if not root.is_dir():
        raise TrainingError(f"{root}: not a directory of class folders")
    problems: list[str] = []
    items: list[MeshItem] = []
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        problems.append(f"{root}: no class folders (one sub-folder per class, named by its label)")
    for folder in folders:
        if not LABEL_RE.match(folder.name):
            problems.append(f"{folder}: the folder name is the label: lower-case letters, digits,"
                            " '_' or '-', at most 40 characters")  # fmt: skip
            continue
        try:
            spec = read_spec(folder, units)
        except ValueError as exc:
            problems.append(str(exc))
            continue
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            problems.append(f"{folder}: no meshes (want {', '.join(MESH_SUFFIXES)})")
            continue
        for f in files:
            sha = hashlib.sha256(f.read_bytes()).hexdigest()
            for k in range(len(spec.instances)):
                item = MeshItem(folder.name, f, sha, k, spec)
                try:
                    item.load()
                except WorldFileError as exc:
                    problems.append(str(exc))
                    break
                items.append(item)
    if problems:
        raise TrainingError("\n".join(problems))
    return items
