"""The training-view data set builder: render, segment and describe partial views of every mesh.

Classes come from `firmware_bridge.sim.meshes.catalog()`: the "known" classes, plus the
other/background class from pybullet's procedural `random_urdfs` and floor/wall clutter
(`clutter_mesh`). The last `HELD_OUT` instances of each known class (and a disjoint set of
other-class meshes) are held out; training meshes get ~80 views on a sphere band, held-out ones
the 16 planar views of the evaluation. Work is spread over processes (one mesh per task) with a
progress bar (or as Ray tasks on a cluster: `robocloud train --ray ADDRESS`); the result is
`train.npz`, `eval.npz` and `manifest.json` in the output folder.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.recognition.esf import N_SAMPLES
from edge_server.recognition.matcher import GROUPS
from edge_server.training import views as vw

OTHER = "other"
HELD_OUT = 3
ESF_SEED = 0
MIN_POINTS = 50


@dataclass(frozen=True)
class Job:
    """One mesh to render: class, instance, split ("train" | "held_out"), source, views, seed."""

    cls: str
    instance: int
    split: str
    source: str
    n_views: int
    seed: int


def clutter_mesh(i: int) -> Any:
    """Floor/wall clutter for the other class: wall panel, wall corner, stool, low step (seeded)."""
    from firmware_bridge.sim.mesh import box, merge

    rng = np.random.default_rng([7, i])
    kind = i % 4
    if kind == 0:  # a free-standing panel (wall segment, door leaf edge-on)
        return box(rng.uniform(0.3, 0.55), rng.uniform(0.02, 0.05), rng.uniform(0.3, 0.55))
    if kind == 1:  # a wall corner
        a = box(rng.uniform(0.3, 0.5), 0.04, rng.uniform(0.3, 0.5))
        w = float(rng.uniform(0.25, 0.45))
        b = box(0.04, w, float(a.extents[2])).translated(
            (float(a.extents[0]) / 2 - 0.02, w / 2, 0.0)
        )
        return merge([a, b]).on_floor()
    if kind == 2:  # a stool: a seat on four legs
        s = float(rng.uniform(0.25, 0.4))
        h = float(rng.uniform(0.3, 0.45))
        legs = [
            box(0.03, 0.03, h).translated((sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), 0.0))
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
        return merge([*legs, box(s, s, 0.03).translated((0.0, 0.0, h))])
    # a low step / doorstop block
    return box(rng.uniform(0.3, 0.55), rng.uniform(0.15, 0.35), rng.uniform(0.05, 0.12))


def plan(views_per_mesh: int = 80, n_other: int = 24, n_clutter: int = 8) -> list[Job]:
    """The split: known classes' last HELD_OUT instances and 8 other-class meshes are held out."""
    from firmware_bridge.sim.meshes import catalog

    jobs: list[Job] = []
    seed = 1000
    for name, c in catalog().items():
        if c.kind != "known":
            continue
        for inst in range(c.instances):
            held = inst >= c.instances - HELD_OUT
            seed += 1
            jobs.append(
                Job(name, inst, "held_out" if held else "train", c.source, views_per_mesh, seed)
            )
    for k in range(n_other + 6):
        held = k >= n_other
        inst = 900 + k if held else k  # disjoint random_urdfs
        seed += 1
        jobs.append(
            Job(OTHER, inst, "held_out" if held else "train", "random_urdfs", views_per_mesh, seed)
        )
    for k in range(n_clutter + 2):
        held = k >= n_clutter
        seed += 1
        jobs.append(
            Job(OTHER, 10_000 + k, "held_out" if held else "train", "clutter", views_per_mesh, seed)
        )
    return jobs


def _mesh(job: Job) -> Any:
    from firmware_bridge.sim.meshes import catalog

    if job.source == "clutter":
        return clutter_mesh(job.instance - 10_000)
    return catalog()[job.cls].make(job.instance)


def run_job(job: Job) -> dict[str, Any]:
    """Render + segment + ESF for one mesh (worker side). Held-out meshes: the 16 planar views."""
    from edge_server.recognition.esf import esf_set

    mesh = _mesh(job)
    rng = np.random.default_rng(job.seed)
    vps = vw.planar_ring(16) if job.split == "held_out" else vw.sphere_band(job.n_views, rng)
    sets, kept, n_points = [], [], []
    misses = 0
    for i, vp in enumerate(vps):
        frame, ids = vw.render_view(mesh, vp, seed=job.seed * 1000 + i)
        pts = vw.segment_object(frame, ids, seed=i)
        if pts is None or pts.shape[0] < MIN_POINTS:
            misses += 1
            continue
        sets.append(esf_set(pts, seed=ESF_SEED, groups=GROUPS, raw=True))
        kept.append(i)
        n_points.append(pts.shape[0])
    return {
        "job": job,
        "raw": np.array(sets, dtype=np.float32).reshape(-1, GROUPS, 640),
        "view": np.array(kept, dtype=np.int16),
        "azimuth": np.array([vps[i].azimuth_rad for i in kept], dtype=np.float32),
        "n_points": np.array(n_points, dtype=np.int32),
        "misses": misses,
    }


def _worker_init() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"


def _run_local(jobs: list[Job], workers: int) -> list[dict[str, Any]]:
    """One mesh per task on a spawn-context process pool of this machine."""
    import multiprocessing as mp

    from tqdm import tqdm

    ctx = mp.get_context("spawn")  # Open3D and numba are not fork-friendly
    with ctx.Pool(workers, initializer=_worker_init) as pool:
        it = pool.imap_unordered(run_job, jobs)
        return list(tqdm(it, total=len(jobs), desc="meshes", unit="mesh"))


def build(
    out: Path,
    workers: int = 2,
    views_per_mesh: int = 80,
    limit: int | None = None,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Build the data set into `out` (train.npz, eval.npz, manifest.json); returns the manifest.
    ray_address: run the meshes as Ray tasks on that cluster (training/ray_jobs.py) instead of
    `workers` local processes; the result is the same for the same plan (seeded per mesh)."""
    jobs = plan(views_per_mesh)
    if limit is not None:  # a quick smoke build: the first `limit` jobs of each split
        jobs = [j for s in ("train", "held_out") for j in [x for x in jobs if x.split == s][:limit]]
    classes = [*sorted({j.cls for j in jobs if j.cls != OTHER}), OTHER]
    t0 = time.time()
    if ray_address:
        from edge_server.training.ray_jobs import run_on_ray

        results, workers = run_on_ray(jobs, ray_address)
    else:
        results = _run_local(jobs, workers)
    results.sort(key=lambda r: (r["job"].split, r["job"].cls, r["job"].instance))
    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, Any] = {}
    for split, fname in (("train", "train.npz"), ("held_out", "eval.npz")):
        rs = [r for r in results if r["job"].split == split]
        raw = np.concatenate([r["raw"] for r in rs])
        np.savez_compressed(
            out / fname,
            raw=raw,
            label=np.concatenate(
                [np.full(len(r["view"]), classes.index(r["job"].cls)) for r in rs]
            ),
            instance=np.concatenate([np.full(len(r["view"]), r["job"].instance) for r in rs]),
            view=np.concatenate([r["view"] for r in rs]),
            azimuth=np.concatenate([r["azimuth"] for r in rs]),
            n_points=np.concatenate([r["n_points"] for r in rs]),
            classes=np.array(classes),
        )
        counts[split] = {
            "meshes": len(rs),
            "views": int(raw.shape[0]),
            "segmentation_misses": int(sum(r["misses"] for r in rs)),
            "instances": {
                c: sorted(r["job"].instance for r in rs if r["job"].cls == c) for c in classes
            },
        }
    manifest = {
        "classes": classes,
        "other_class": OTHER,
        "split": counts,
        "jobs": [asdict(r["job"]) for r in results],
        "views": {
            "train": f"{views_per_mesh} per mesh on a sphere band: azimuth spread, "
            "range 1.0-1.8 m, camera height 0.9-1.3 m, axis on the object centre",
            "held_out": "16 planar viewpoints 22.5 deg apart, range 1.3 m, camera height 1.1 m",
            "crop": "Kinect intrinsics (f=525 px) cropped around the object",
        },
        "segmentation": vw.SEGMENTATION,
        "esf": {"seed": ESF_SEED, "samples": N_SAMPLES, "groups": GROUPS},
        "min_points": MIN_POINTS,
        "seconds": round(time.time() - t0, 1),
        "workers": workers,
        "executor": "ray" if ray_address else "processes",
        "versions": _versions(),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def _versions() -> dict[str, str]:
    import importlib.metadata as md
    import subprocess

    vs = {"python": platform.python_version()}
    # the robot-side code the views went through (it changes under active development)
    for name, paths in (("agent", ["agent"]), ("firmware_bridge.sim", ["firmware_bridge/sim"])):
        try:
            res = subprocess.run(
                ["git", "log", "-1", "--format=%h %cI", "--", *paths],
                capture_output=True,
                text=True,
                timeout=10,
                cwd=Path(__file__).resolve().parents[2],
            )
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--", *paths],
                capture_output=True,
                text=True,
                timeout=10,
                cwd=Path(__file__).resolve().parents[2],
            ).stdout.strip()
            vs[f"git:{name}"] = res.stdout.strip() + (" +uncommitted" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            vs[f"git:{name}"] = "unknown"
    for p in (
        "numpy",
        "numba",
        "open3d-cpu",
        "trimesh",
        "pybullet",
        "scikit-learn",
        "skl2onnx",
        "onnxruntime",
    ):
        try:
            vs[p] = md.version(p)
        except md.PackageNotFoundError:
            vs[p] = "absent"
    return vs


def load(path: Path) -> dict[str, np.ndarray]:
    """Read train.npz / eval.npz; adds `esf` (N, 640) and `sets` (N, G, 640), normalised."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    raw = d["raw"].astype(np.float64)
    full = raw.sum(axis=1)
    d["esf"] = (full / full.sum(axis=1, keepdims=True)).astype(np.float32)
    d["sets"] = (raw / raw.sum(axis=2, keepdims=True)).astype(np.float32)
    return d
