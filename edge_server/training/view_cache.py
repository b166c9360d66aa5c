"""Rendered, segmented and described views of a user's meshes, cached per mesh by content hash.

For each `MeshItem` (a file × an instance of its class.toml): `n_train` training views on the
sphere band and the 16 planar views of the evaluation (`views.py`, the same sensor model and the
agent's own segmentation as the shipped classes), each as its raw 4-group ESF histograms. The
cache file is `<cache>/<item.key>-<n_train>-v<VERSION>.npz`: the key hashes the file's bytes and
every parameter that changes the geometry, so editing a mesh re-renders it and nothing else;
adding a class renders only its meshes. Work is spread over spawn processes, one mesh per task.
"""

from __future__ import annotations

import contextlib
import logging
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.recognition.matcher import GROUPS
from edge_server.training import views as vw
from edge_server.training.user_classes import MeshItem

log = logging.getLogger(__name__)
VERSION = 1  # bump when rendering or segmentation of the cached views changes meaning
ESF_SEED = 0
MIN_POINTS = 50
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "robocloud/views"


@dataclass(frozen=True, eq=False)
class MeshViews:
    """raw: (V, G, 640) un-normalised group histograms; split: 0 training, 1 planar (held-out /
    calibration); view: the viewpoint index within its split."""

    item: MeshItem
    raw: np.ndarray
    split: np.ndarray
    view: np.ndarray
    misses: int

    def esf(self) -> np.ndarray:
        full = self.raw.astype(np.float64).sum(axis=1)
        out: np.ndarray = full / np.clip(full.sum(axis=1, keepdims=True), 1e-12, None)
        return out.astype(np.float32)

    def sets(self) -> np.ndarray:
        r = self.raw.astype(np.float64)
        out: np.ndarray = r / np.clip(r.sum(axis=2, keepdims=True), 1e-12, None)
        return out.astype(np.float32)


def _path(cache: Path, item: MeshItem, n_train: int) -> Path:
    return cache / f"{item.key}-{n_train}-v{VERSION}.npz"


def render_item(args: tuple[MeshItem, int]) -> dict[str, Any]:
    """(worker) Render + segment + describe one mesh item's training and planar views."""
    from edge_server.recognition.esf import esf_set

    item, n_train = args
    mesh = item.load().mesh
    seed = zlib.crc32(item.key.encode())
    rng = np.random.default_rng(seed)
    plan = [(0, i, vp) for i, vp in enumerate(vw.sphere_band(n_train, rng))]
    plan += [(1, i, vp) for i, vp in enumerate(vw.planar_ring(16))]
    raw, split, view, misses = [], [], [], 0
    for j, (s, i, vp) in enumerate(plan):
        frame, ids = vw.render_view(mesh, vp, seed=(seed % 100_000) * 1000 + j)
        pts = vw.segment_object(frame, ids, seed=j)
        if pts is None or pts.shape[0] < MIN_POINTS:
            misses += 1
            continue
        raw.append(esf_set(pts, seed=ESF_SEED, groups=GROUPS, raw=True))
        split.append(s)
        view.append(i)
    return {
        "raw": np.array(raw, dtype=np.float32).reshape(-1, GROUPS, 640),
        "split": np.array(split, dtype=np.int8),
        "view": np.array(view, dtype=np.int16),
        "misses": misses,
    }


def _worker_init() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    with contextlib.suppress(OSError):
        os.nice(5)


def views_for(
    items: list[MeshItem], cache: Path, n_train: int = 80, workers: int = 2
) -> list[MeshViews]:
    """Views of every item, rendering only those not cached yet."""
    import multiprocessing as mp

    cache.mkdir(parents=True, exist_ok=True)
    todo = [it for it in items if not _path(cache, it, n_train).is_file()]
    log.info("views: %d mesh(es) cached, %d to render (%d training + 16 planar views each)",
             len(items) - len(todo), len(todo), n_train)  # fmt: skip
    if todo:
        jobs = [(it, n_train) for it in todo]
        if workers <= 1 or len(todo) == 1:
            results = [render_item(j) for j in jobs]
        else:
            ctx = mp.get_context("spawn")  # Open3D and numba are not fork-friendly
            with ctx.Pool(min(workers, len(todo)), initializer=_worker_init) as pool:
                results = pool.map(render_item, jobs, chunksize=1)
        for it, r in zip(todo, results, strict=True):
            tmp = _path(cache, it, n_train).with_suffix(".tmp.npz")
            np.savez_compressed(tmp, raw=r["raw"], split=r["split"], view=r["view"],
                                misses=np.asarray(r["misses"]))  # fmt: skip
            os.replace(tmp, _path(cache, it, n_train))
    out = []
    for it in items:
        with np.load(_path(cache, it, n_train), allow_pickle=False) as z:
            out.append(MeshViews(it, z["raw"], z["split"], z["view"], int(z["misses"])))
    return out
