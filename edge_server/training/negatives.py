"""A broader "other" universe for the open-set confidence: negative meshes outside everything else.

The voter's `other` class saw 24 pybullet `random_urdfs`; the open-set confidence
(`edge_server.recognition.openset`) also asks how close a view is to *anything that is not a
known class*. Its negative reference views come from meshes that are in neither the training nor
the held-out data, the calibration instances, the development set (random_urdfs 300–339 and
pybullet robot links) nor the committed evaluation universe (`edge_server.eval.openset_universe`,
which leaves every random_urdf and every robot part out):

- `other` 100–219: pybullet_data's procedural `random_urdfs` 100–219 (zlib licence; the
  training uses 000–023 and 924–929), scaled as the catalog's other class;
- `negative <kind>` 0–29 for five kinds the project generates here (no licence question):
  convex hulls of random points, superellipsoids with random exponents, prisms over random
  star polygons, compounds of 2–4 overlapping boxes/cylinders, and bent tubes. Written after the
  previous session's per-family table had shown which unfamiliar families kept a known label
  (docs/recognition.md says so); no evaluation mesh is copied or looked at.

Each mesh: stable resting pose (convex hull, as the evaluation universe's rule 4), largest extent
uniform in [0.10, 0.35] m, random yaw; rendered from the evaluation's 16 planar viewpoints by
`edge_server.eval.openset_data.render_job` (the same sensor model and segmentation).
"""

from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np

RANDOM_URDFS = range(100, 220)
KINDS = ("hull", "superellipsoid", "prism", "compound", "tube")
PER_KIND = 30
SOURCE = "S"  # MeshJob.source of the project's procedural negatives


def _superellipsoid(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    e1, e2 = rng.uniform(0.25, 2.5, 2)
    a = rng.uniform(0.3, 1.0, 3)
    nu, nv = 24, 32
    u = np.linspace(-math.pi / 2, math.pi / 2, nu)
    v = np.linspace(-math.pi, math.pi, nv, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")

    def f(w: np.ndarray, e: float) -> np.ndarray:
        r: np.ndarray = np.sign(w) * np.abs(w) ** e
        return r

    x = a[0] * f(np.cos(uu), e1) * f(np.cos(vv), e2)
    y = a[1] * f(np.cos(uu), e1) * f(np.sin(vv), e2)
    z = a[2] * f(np.sin(uu), e1)
    verts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(nu - 1):
        for j in range(nv):
            p, q = i * nv + j, i * nv + (j + 1) % nv
            faces += [(p, q, p + nv), (q, q + nv, p + nv)]
    return verts, np.array(faces)


def _prism(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    n = int(rng.integers(3, 10))
    ang = np.sort(rng.uniform(0, 2 * math.pi, n))
    rad = rng.uniform(0.3, 1.0, n) if rng.random() < 0.6 else np.ones(n)
    h = float(rng.uniform(0.1, 1.5))
    ring = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    top = np.c_[ring, np.full(n, h)]
    verts = np.vstack([np.c_[ring, np.zeros(n)], top, [[0, 0, 0], [0, 0, h]]])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + i), (j, n + j, n + i), (2 * n, j, i), (2 * n + 1, n + i, n + j)]
    return verts, np.array(faces)


def _compound(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    parts = []
    for _ in range(int(rng.integers(2, 5))):
        if rng.random() < 0.5:
            m = trimesh.creation.box(extents=rng.uniform(0.1, 1.0, 3))
        else:
            r, h = float(rng.uniform(0.05, 0.4)), float(rng.uniform(0.1, 1.0))
            m = trimesh.creation.cylinder(radius=r, height=h, sections=20)
        m.apply_transform(trimesh.transformations.random_rotation_matrix(rng.random(3)))
        m.apply_translation(rng.uniform(-0.35, 0.35, 3))
        parts.append(m)
    c: Any = trimesh.util.concatenate(parts)
    return np.asarray(c.vertices), np.asarray(c.faces)


def _tube(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    from firmware_bridge.sim.procedural import tube

    n = int(rng.integers(3, 7))
    path = np.cumsum(rng.normal(0, 0.35, (n, 3)), axis=0)
    m = tube(path, float(rng.uniform(0.04, 0.15)))
    return m.vertices, m.faces


def procedural_negative(kind: str, instance: int) -> Any:
    """Instance `instance` of a procedural negative kind, on the floor (a `sim.mesh.Mesh`)."""
    import trimesh

    from firmware_bridge.sim.mesh import Mesh

    rng = np.random.default_rng([zlib.crc32(kind.encode()), instance])
    if kind == "hull":
        pts = rng.normal(0, 1, (int(rng.integers(5, 20)), 3)) * rng.uniform(0.2, 1.0, 3)
        h: Any = trimesh.Trimesh(pts).convex_hull
        verts, faces = np.asarray(h.vertices), np.asarray(h.faces)
    elif kind == "superellipsoid":
        verts, faces = _superellipsoid(rng)
    elif kind == "prism":
        verts, faces = _prism(rng)
    elif kind == "compound":
        verts, faces = _compound(rng)
    elif kind == "tube":
        verts, faces = _tube(rng)
    else:
        raise ValueError(f"unknown negative kind {kind!r}")
    hull: Any = trimesh.Trimesh(verts, faces, process=False).convex_hull
    poses, probs = trimesh.poses.compute_stable_poses(hull, n_samples=1, sigma=0.0)
    pose = poses[int(np.argmax(probs))] if len(probs) else np.eye(4)
    verts = verts @ pose[:3, :3].T + pose[:3, 3]
    mesh = Mesh(verts, np.asarray(faces, dtype=np.int32))
    mesh = mesh.scaled(float(rng.uniform(0.10, 0.35)) / float(mesh.extents.max()))
    return mesh.rotated_z(float(rng.uniform(0, 2 * math.pi))).on_floor()


def plan_negatives() -> list[Any]:
    """The negative universe's render jobs (group "negative"), in a fixed order."""
    from edge_server.eval.openset_data import MeshJob

    jobs = [MeshJob("negative", "other", k) for k in RANDOM_URDFS]
    jobs += [
        MeshJob("negative", f"negative {k}", i, SOURCE, k) for k in KINDS for i in range(PER_KIND)
    ]
    return jobs
