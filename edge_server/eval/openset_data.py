"""Views for the open-set evaluation: calibration, held-out known and unfamiliar instances.

Three disjoint groups of meshes, all rendered from the evaluation's 16 planar viewpoints through
the shared sensor model and `agent.perception.segment` (`edge_server.training.views`), exactly
as the held-out views of `robocloud train`:

- `calibration`: 3 new instances of every known class (indices `instances`, `instances + 1`,
  `instances + 2` of `firmware_bridge.sim.meshes.catalog()`; training uses 0..instances-4 and the
  held-out split the last 3 below `instances`) — the only data any threshold is chosen on;
- `held_out`: the training split's held-out instances of the known classes (the last 3);
- `unfamiliar`: 2 instances of every family of `openset_universe.families()`.

Each mesh's views are cached as one .npz (raw ESF group counts, as `dataset.run_job` stores them)
under the cache folder, so the expensive part (render + segment + describe) runs once.
"""

from __future__ import annotations

import logging
import math
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.eval.openset_universe import Family, families
from edge_server.recognition.matcher import GROUPS

log = logging.getLogger(__name__)
N_CAL = 3
N_UNFAMILIAR = 2
N_VIEWS = 16
MIN_POINTS = 50
ESF_SEED = 0
DEFAULT_CACHE = Path(os.environ.get("ROBOCLOUD_OPENSET_CACHE", "/work/cache/openset"))


@dataclass(frozen=True)
class MeshJob:
    """One mesh to render: group, class (known) or family name, instance, source path, seed."""

    group: str  # "calibration" | "held_out" | "unfamiliar"
    cls: str
    instance: int
    source: str = ""
    path: str = ""

    @property
    def key(self) -> str:
        safe = self.cls.replace(" ", "_")
        return f"{self.group}-{safe}-{self.instance}"

    @property
    def seed(self) -> int:
        return zlib.crc32(self.key.encode()) % (1 << 30)


def plan() -> list[MeshJob]:
    """Every mesh of the evaluation, in a fixed order."""
    from firmware_bridge.sim.meshes import catalog

    jobs: list[MeshJob] = []
    for name, c in catalog().items():
        if c.kind != "known":
            continue
        jobs += [MeshJob("calibration", name, c.instances + k) for k in range(N_CAL)]
        jobs += [MeshJob("held_out", name, c.instances - 3 + k) for k in range(3)]
    for f in families():
        jobs += [MeshJob("unfamiliar", f.name, i, f.source, f.path) for i in range(N_UNFAMILIAR)]
    return jobs


def source_root(source: str, cache: Path) -> Path:
    """Where a source's files are (pybullet_data from the wheel, the rest from the cache)."""
    if source == "P":
        from firmware_bridge.sim.meshes import pybullet_data_dir

        return pybullet_data_dir()
    sub = {
        "C": "libcgal-demo",
        "G": "geomview/usr/share/geomview",
        "A": "assimp-testmodels/usr/share/assimp/models",
    }[source]
    return cache / "src" / sub


def unfamiliar_mesh(family: Family, instance: int, cache: Path) -> Any:
    """Instance of an unfamiliar family (rule 4 of openset_universe): stable pose, size, stretch."""
    import trimesh

    from firmware_bridge.sim.mesh import Mesh

    path = source_root(family.source, cache) / family.path
    tm: Any = trimesh.load(str(path), force="mesh", process=False)
    verts = np.asarray(tm.vertices, dtype=np.float64)
    faces = np.asarray(tm.faces, dtype=np.int64)
    hull: Any = trimesh.Trimesh(verts, faces, process=False).convex_hull
    poses, probs = trimesh.poses.compute_stable_poses(hull, n_samples=1, sigma=0.0)
    pose = poses[int(np.argmax(probs))] if len(probs) else np.eye(4)
    verts = verts @ pose[:3, :3].T + pose[:3, 3]
    rng = np.random.default_rng([zlib.crc32(family.name.encode()), instance])
    size = float(rng.uniform(0.12, 0.35))
    stretch = rng.uniform(0.9, 1.1, 3)
    yaw = float(rng.uniform(0, 2 * math.pi))
    mesh = Mesh(verts, faces.astype(np.int32))
    mesh = mesh.scaled(size / float(mesh.extents.max()))
    mesh = mesh.scaled((float(stretch[0]), float(stretch[1]), float(stretch[2])))
    return mesh.rotated_z(yaw).on_floor()


def job_mesh(job: MeshJob, cache: Path) -> Any:
    """The mesh of one job (known classes from the catalog; procedural negatives)."""
    from edge_server.training.negatives import SOURCE, procedural_negative

    if job.source == SOURCE:
        return procedural_negative(job.path, job.instance)
    if job.source:  # a mesh file (unfamiliar families; development meshes)
        fam = Family(job.cls, job.source, job.path)
        return unfamiliar_mesh(fam, job.instance, cache)
    from firmware_bridge.sim.meshes import catalog

    return catalog()[job.cls].make(job.instance)


def render_job(job: MeshJob, cache: Path) -> dict[str, Any]:
    """Render, segment and describe the 16 planar views of one mesh (worker side)."""
    from edge_server.recognition.esf import esf_set
    from edge_server.training import views as vw

    out: dict[str, Any] = {"raw": [], "view": [], "n_points": [], "misses": [], "error": ""}
    try:
        mesh = job_mesh(job, cache)
    except Exception as exc:  # a mesh that cannot be built: recorded, every view a miss
        log.warning("open-set: %s: mesh failed: %s", job.key, exc)
        out["error"] = f"mesh: {type(exc).__name__}: {exc}"[:300]
        out["misses"] = [f"mesh {type(exc).__name__}"] * N_VIEWS
        return out
    for i, vp in enumerate(vw.planar_ring(N_VIEWS)):
        try:
            frame, ids = vw.render_view(mesh, vp, seed=job.seed * 100 + i)
            pts = vw.segment_object(frame, ids, seed=i)
        except Exception as exc:  # a perception fault: counted as a miss, with its name
            out["misses"].append(f"view {i}: {type(exc).__name__}: {exc}"[:200])
            continue
        if pts is None or pts.shape[0] < MIN_POINTS:
            out["misses"].append(f"view {i}: not segmented")
            continue
        try:
            raw = esf_set(pts, seed=ESF_SEED, groups=GROUPS, raw=True)
        except Exception as exc:
            out["misses"].append(f"view {i}: esf {type(exc).__name__}")
            continue
        out["raw"].append(raw)
        out["view"].append(i)
        out["n_points"].append(int(pts.shape[0]))
    return out


def _work(args: tuple[MeshJob, str]) -> tuple[MeshJob, dict[str, Any]]:
    job, cache = args
    os.environ["OMP_NUM_THREADS"] = "1"
    return job, render_job(job, Path(cache))


def build_cache(cache: Path, workers: int = 2, jobs: list[MeshJob] | None = None) -> int:
    """Render every job whose views are not cached yet; returns how many were rendered."""
    import json
    import multiprocessing as mp

    from tqdm import tqdm

    todo = [j for j in (jobs if jobs is not None else plan()) if not _path(cache, j).is_file()]
    if not todo:
        return 0
    (cache / "views").mkdir(parents=True, exist_ok=True)
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        it = pool.imap_unordered(_work, [(j, str(cache)) for j in todo])
        for job, r in tqdm(it, total=len(todo), desc="open-set meshes", unit="mesh"):
            raw = np.array(r["raw"], dtype=np.float32).reshape(-1, GROUPS, 640)
            np.savez_compressed(
                _path(cache, job),
                raw=raw,
                view=np.array(r["view"], dtype=np.int16),
                n_points=np.array(r["n_points"], dtype=np.int32),
                misses=np.array(json.dumps(r["misses"] + ([r["error"]] if r["error"] else []))),
            )
    return len(todo)


def _path(cache: Path, job: MeshJob) -> Path:
    return cache / "views" / f"{job.key}.npz"


@dataclass(frozen=True)
class MeshViews:
    """Cached views of one mesh: ESF (V, 640), descriptor sets (V, G, 640), view indices."""

    job: MeshJob
    esf: np.ndarray
    sets: np.ndarray
    view: np.ndarray
    n_points: np.ndarray
    misses: list[str]


def load_cache(cache: Path, jobs: list[MeshJob] | None = None) -> list[MeshViews]:
    """Read every job's cached views (build_cache first)."""
    import json

    out = []
    for job in jobs if jobs is not None else plan():
        with np.load(_path(cache, job), allow_pickle=False) as z:
            raw = z["raw"].astype(np.float64)
            misses = list(json.loads(str(z["misses"])))
            view, n_points = z["view"].astype(int), z["n_points"].astype(int)
        if raw.shape[0]:
            full = raw.sum(axis=1)
            e = (full / full.sum(axis=1, keepdims=True)).astype(np.float32)
            s = (raw / raw.sum(axis=2, keepdims=True)).astype(np.float32)
        else:
            e = np.zeros((0, 640), np.float32)
            s = np.zeros((0, GROUPS, 640), np.float32)
        out.append(MeshViews(job, e, s, view, n_points, misses))
    return out
