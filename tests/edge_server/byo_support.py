"""Meshes the catalog does not have, generated with trimesh primitives (no files shipped).

A dumbbell: two balls joined by a bar, lying on the floor (bar along x) — no catalog class has
two lobes. Instances differ in ball radius, bar length and thickness; each is written in one of
the formats users have (OBJ, STL, PLY, OFF, GLB), in millimetres for STL (CAD's habit) so that
the unit detection is exercised.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FORMATS = (".obj", ".stl", ".ply", ".off", ".glb")


def dumbbell(rng: np.random.Generator) -> object:
    import trimesh

    r = float(rng.uniform(0.045, 0.065))
    length = float(rng.uniform(0.22, 0.3))
    bar = float(rng.uniform(0.013, 0.02))
    a = trimesh.creation.icosphere(subdivisions=2, radius=r)
    b = trimesh.creation.icosphere(subdivisions=2, radius=r)
    a.apply_translation((-length / 2, 0.0, 0.0))
    b.apply_translation((length / 2, 0.0, 0.0))
    rod = trimesh.creation.cylinder(radius=bar, height=length, sections=16)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    return trimesh.util.concatenate([a, b, rod])


def write_dumbbells(folder: Path, n: int, seed: int = 0, first_format: int = 0) -> list[Path]:
    """n dumbbell files in `folder` (formats cycling through FORMATS; STL in mm)."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        m = dumbbell(rng)
        ext = FORMATS[(first_format + i) % len(FORMATS)]
        if ext == ".glb":  # glTF is y-up: stand the z-up mesh in y-up coordinates
            import trimesh

            m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))
        if ext == ".stl":
            m.apply_scale(1000.0)
        p = folder / f"dumbbell_{seed}_{i}{ext}"
        m.export(p)
        out.append(p)
    return out
