"""Re-localising a repeated mission on the objects already on the map (issue 18; pure, numpy).

Between two missions the robot's odometry frame drifts: the second mission starts where the
first did not leave it exactly, so every object it reports is off by one rigid 2D motion
(rotation about the vertical + translation). `relocalise` finds that motion from the object
positions alone, without knowing which new object is which known one, and while some objects
moved or vanished (outliers): every pair of new objects is matched against every pair of known
objects at the same mutual distance (± `pair_tol_m`); each such hypothesis is a rigid motion
(`rigid_fit` on two points); the one that brings the most new objects within `inlier_m` of a
known object wins (ties: the smaller residual), and is refitted by least squares (Kabsch) on
its inliers. Exhaustive, so deterministic: n new and m known objects make at most
n(n-1)/2 x m(m-1) hypotheses (a room's 6-15 objects: a few thousand).

Not wired into the edge daemon yet: the daemon's map association still runs in the frame the
robot reports (docs/map.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from edge_server.errors import MapError

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Rigid2D:
    """p_map = R(theta) @ p_odom + (tx, ty); metres, radians."""

    tx: float
    ty: float
    theta: float

    def apply(self, xy: F64) -> F64:
        c, s = math.cos(self.theta), math.sin(self.theta)
        r = np.array([[c, -s], [s, c]])
        out: F64 = np.asarray(xy, dtype=np.float64) @ r.T + np.array([self.tx, self.ty])
        return out


@dataclass(frozen=True)
class Relocalisation:
    """The correction, which new objects it rests on (indices into `new`, with their known
    partners), and the inliers' mean distance to their partners before and after it (m)."""

    transform: Rigid2D
    inliers: tuple[tuple[int, int], ...]
    error_before_m: float
    error_after_m: float


def rigid_fit(src: F64, dst: F64) -> Rigid2D:
    """Least-squares rotation + translation taking src (n x 2) onto dst (n x 2), n >= 2."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or len(src) < 2:
        raise MapError(f"rigid_fit needs two n x 2 arrays with n >= 2, got {src.shape}")
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a * b)))
    c, s = math.cos(theta), math.sin(theta)
    t = cd - np.array([[c, -s], [s, c]]) @ cs
    return Rigid2D(float(t[0]), float(t[1]), theta)


def _pairs_within(moved: F64, known: F64, inlier_m: float) -> list[tuple[int, int, float]]:
    """One-to-one nearest pairs (new index, known index, distance) within inlier_m."""
    d = np.linalg.norm(moved[:, None, :] - known[None, :, :], axis=2)
    out: list[tuple[int, int, float]] = []
    used_n: set[int] = set()
    used_k: set[int] = set()
    for flat in np.argsort(d, axis=None):
        i, k = divmod(int(flat), d.shape[1])
        if d[i, k] > inlier_m:
            break
        if i not in used_n and k not in used_k:
            used_n.add(i)
            used_k.add(k)
            out.append((i, k, float(d[i, k])))
    return out


def relocalise(
    new: F64,
    known: F64,
    *,
    inlier_m: float = 0.15,
    pair_tol_m: float = 0.1,
    min_inliers: int = 3,
) -> Relocalisation | None:
    """The rigid motion taking the new mission's object positions (odometry frame, n x 2) onto
    the map's (m x 2), or None when fewer than `min_inliers` objects agree on one."""
    new, known = np.asarray(new, np.float64), np.asarray(known, np.float64)
    if new.ndim != 2 or known.ndim != 2 or new.shape[1:] != (2,) or known.shape[1:] != (2,):
        raise MapError("relocalise needs n x 2 and m x 2 positions")
    if not (np.isfinite(new).all() and np.isfinite(known).all()):
        raise MapError("relocalise: positions must be finite")
    if len(new) < 2 or len(known) < 2:
        return None
    dn = np.linalg.norm(new[:, None] - new[None, :], axis=2)
    dk = np.linalg.norm(known[:, None] - known[None, :], axis=2)
    best: tuple[int, float, Rigid2D] | None = None
    n = len(new)
    for i in range(n):
        for j in range(i + 1, n):
            if dn[i, j] < 2 * pair_tol_m:
                continue  # too close together to fix a rotation
            ks, ls = np.nonzero(np.abs(dk - dn[i, j]) <= pair_tol_m)
            for k, l_ in zip(ks.tolist(), ls.tolist(), strict=True):
                if k == l_:
                    continue
                t = rigid_fit(new[[i, j]], known[[k, l_]])
                pairs = _pairs_within(t.apply(new), known, inlier_m)
                score = (len(pairs), -sum(p[2] for p in pairs))
                if best is None or score > (best[0], best[1]):
                    best = (score[0], score[1], t)
    if best is None or best[0] < min_inliers:
        return None
    pairs = _pairs_within(best[2].apply(new), known, inlier_m)
    idx_n = [p[0] for p in pairs]
    idx_k = [p[1] for p in pairs]
    fit = rigid_fit(new[idx_n], known[idx_k])
    before = float(np.mean(np.linalg.norm(new[idx_n] - known[idx_k], axis=1)))
    after = float(np.mean(np.linalg.norm(fit.apply(new[idx_n]) - known[idx_k], axis=1)))
    return Relocalisation(fit, tuple(zip(idx_n, idx_k, strict=True)), before, after)


def in_view(
    xy: F64,
    pose: tuple[float, float, float],
    *,
    fov_deg: float = 57.0,
    near_m: float = 1.0,
    far_m: float = 3.5,
) -> npt.NDArray[np.bool_]:
    """Which points (n x 2, map frame) lie in a camera's horizontal field of view from a base
    pose (x, y, theta), between near_m and far_m horizontally (the pass-through). Occlusion
    is not modelled: a point behind another object counts as in view."""
    d = np.asarray(xy, np.float64) - np.array(pose[:2])
    r = np.hypot(d[:, 0], d[:, 1])
    bearing = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
    off = np.abs((bearing + math.pi) % (2 * math.pi) - math.pi)
    mask: npt.NDArray[np.bool_] = (r >= near_m) & (r <= far_m) & (off <= math.radians(fov_deg) / 2)
    return mask


def vanished(
    known: F64,
    seen: F64,
    poses: list[tuple[float, float, float]],
    mission: str,
    *,
    radius_m: float = 0.5,
    min_frames: int = 2,
    **view: float,
) -> list[tuple[int, str]]:
    """Known objects (indices into `known`) to retire after a mission, with the reason: each
    was in the camera's view (`in_view`) from at least `min_frames` of the mission's poses
    (map frame, after re-localisation) and the mission saw nothing within radius_m of it.
    An object whose place was never in view is kept: not seen is not gone."""
    known, seen = np.asarray(known, np.float64), np.asarray(seen, np.float64).reshape(-1, 2)
    views = np.zeros(len(known), dtype=np.int64)
    for pose in poses:
        views += in_view(known, pose, **view)
    out = []
    for i, p in enumerate(known):
        near = len(seen) and float(np.min(np.linalg.norm(seen - p, axis=1))) <= radius_m
        if views[i] >= min_frames and not near:
            out.append(
                (
                    i,
                    f"not seen at its place in mission {mission} while its place was in view "
                    f"({int(views[i])} frames)",
                )
            )
    return out
