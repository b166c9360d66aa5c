"""A user's mesh file as a simulator object: units, up axis, scale, stretch, sanity limits.

Shared by world files (`mesh = "file.obj"` objects, world.py) and `robocloud train --meshes`
(edge_server/training/user_classes.py), so that the object the robot sees in a simulated room is
the object the mission cloud was trained on. Files load through trimesh (`mesh.load_mesh_file`:
OBJ, PLY, STL, OFF, GLB/glTF; quads triangulated; all parts merged).

Units: a file's numbers are metres, centimetres or millimetres. Without an explicit unit the
largest extent decides: below `AUTO_M_BELOW` (5) the file is taken as metres, else as
millimetres (CAD's default; STL carries no unit at all). Give the unit when that guess is wrong
(a 10 m model in metres, a 3 cm part in mm would be 3 — taken as metres and refused as too
large… or the other way round): the size limits below turn a wrong guess into a clear error,
never a silently giant or microscopic object.

Up axis: the file's axis that points up in the room ("z" default; glTF's specification is +y up,
so GLB/glTF default to "y"). The mesh is rotated so that axis becomes +z, then centred on the z
axis and set on the floor (z = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_bridge.errors import WorldFileError
from firmware_bridge.sim.mesh import F64, Mesh, load_mesh_file, rot_x

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
UP_AXES = ("z", "y", "x", "-z", "-y", "-x")
AUTO_M_BELOW = 5.0
MIN_EXTENT_M = 0.03
"""Smallest largest-extent the robot's 1.3 m viewpoints and 1 mm-class depth noise can see."""
MAX_EXTENT_M = 2.0
"""Largest: the viewpoint circle (1.3 m) and the pass-through (1.0 m near) must clear it."""
MAX_TRIANGLES = 2_000_000


def rot_y(angle_rad: float) -> F64:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    t = np.eye(4)
    t[0, 0], t[0, 2], t[2, 0], t[2, 2] = c, s, -s, c
    return t


def up_transform(up: str) -> F64:
    """4x4 rotation taking the file's `up` axis to +z."""
    rot = {
        "z": np.eye(4),
        "y": rot_x(math.pi / 2),  # +y -> +z
        "-y": rot_x(-math.pi / 2),
        "x": rot_y(-math.pi / 2),  # +x -> +z
        "-x": rot_y(math.pi / 2),
        "-z": rot_x(math.pi),
    }
    if up not in rot:
        raise WorldFileError(f"up axis must be one of {UP_AXES}, got {up!r}")
    out: F64 = rot[up]
    return out


def default_up(path: Path) -> str:
    return "y" if path.suffix.lower() in (".glb", ".gltf") else "z"


def detect_units(largest_extent: float) -> str:
    """The unit a file's largest extent most likely is in (see the module doc)."""
    return "m" if largest_extent < AUTO_M_BELOW else "mm"


@dataclass(frozen=True)
class Loaded:
    """A normalised user mesh (metres, z up, on the floor) and how it got there."""

    mesh: Mesh
    units: str
    units_detected: bool
    up: str
    triangles: int


def load_user_mesh(
    path: str | Path,
    units: str | None = None,
    up: str | None = None,
    scale: float = 1.0,
    stretch: tuple[float, float, float] = (1.0, 1.0, 1.0),
    size_m: float | None = None,
    check_size: bool = True,
) -> Loaded:
    """Load `path` and normalise it. size_m: rescale so the largest extent is that many metres
    (after units and up axis; before `scale` and `stretch`). Raises `WorldFileError` with one
    line naming the file for an unreadable, empty, non-finite, far too small or too large mesh."""
    p = Path(path)
    m = load_mesh_file(p)
    if m.faces.shape[0] > MAX_TRIANGLES:
        raise WorldFileError(f"{p}: {m.faces.shape[0]} triangles (> {MAX_TRIANGLES})")
    area = float(np.linalg.norm(m.face_normals(), axis=1).sum())
    if area == 0.0:
        raise WorldFileError(f"{p}: every triangle is degenerate (no surface)")
    ext = float(m.extents.max())
    if not ext > 0:
        raise WorldFileError(f"{p}: the mesh has zero size")
    detected = units is None
    unit = detect_units(ext) if units is None else units
    if unit not in UNITS:
        raise WorldFileError(f"{p}: units must be one of {sorted(UNITS)}, got {unit!r}")
    axis = up or default_up(p)
    m = m.scaled(UNITS[unit]).transformed(up_transform(axis))
    if size_m is not None:
        if not size_m > 0:
            raise WorldFileError(f"{p}: size_m must be > 0, got {size_m}")
        m = m.scaled(size_m / float(m.extents.max()))
    if not (scale > 0 and all(s > 0 for s in stretch)):
        raise WorldFileError(f"{p}: scale and stretch must be > 0, got {scale}, {stretch}")
    m = m.scaled(tuple(float(scale * s) for s in stretch))  # type: ignore[arg-type]
    m = m.on_floor()
    got = float(m.extents.max())
    if check_size and not MIN_EXTENT_M <= got <= MAX_EXTENT_M:
        how = "detected" if detected else "given"
        word = "small" if got < MIN_EXTENT_M else "large"
        raise WorldFileError(
            f"{p}: far too {word}: largest extent {got:.4g} m with units {unit!r} ({how}; file "
            f"extent {ext:.4g}); allowed {MIN_EXTENT_M}-{MAX_EXTENT_M} m — give --units, units "
            "or size_m in class.toml, or scale in the world file"
        )
    return Loaded(m, unit, detected, axis, int(m.faces.shape[0]))
