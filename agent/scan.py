"""A laser-like scan from a band of depth rows (pure): the geometric map's input.

The camera looks down (the paper: ~45°), so no image row is a horizontal laser line. Instead the
valid pixels of a band of rows are projected into the base frame, those between `min_height_m`
and `max_height_m` above the floor (obstacles, not the floor) are binned by bearing over the
camera's horizontal field of view, and each bin keeps its nearest horizontal range from the base
centre. A bin with no obstacle but floor points (below `min_height_m`, above -`min_height_m`)
reports **minus** its farthest floor range (`floor_free`, default): the camera saw free floor up
to there and nothing in between, but no obstacle (the edge clears the beam without a hit). A bin
with neither reports 0 (no return): a downward-looking camera sees only a short stretch of
floor, which is not evidence of free space up to range_max.
"""

from __future__ import annotations

__all__ = ["Scan", "ScanConfig", "depth_scan"]

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.config import ScanConfig
from firmware_bridge.camera.base import Frame, Intrinsics

FRONT_GAP_M = 0.15  # a gap this long along a bin ends the nearest obstacle's front
MAX_EXTENT_M = 1.0  # the deepest front reported


@dataclass(frozen=True)
class Scan:
    """angle_min / angle_increment: radians in the base frame (counter-clockwise, 0 = ahead);
    ranges: (n_bins,) float32 metres from the base centre, > 0 = the nearest obstacle, < 0 =
    free floor up to -range and no obstacle, 0 = no return."""

    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    # the column model (see the module docstring): camera height above the floor (m), slope of
    # the band's upper view limit (seen up to sensor_z - d * top_slope at horizontal distance d),
    # per positive range the height of its obstacle's lowest point (m; 0 otherwise)
    sensor_z: float = 0.0
    top_slope: float = 0.0
    heights: npt.NDArray[np.float32] | None = None
    # per positive range the depth of its obstacle's front along the bin (m; 0 otherwise)
    extents: npt.NDArray[np.float32] | None = None


def depth_scan(frame: Frame, config: ScanConfig | None = None) -> Scan:
    """Scan of one frame; never raises on empty or invalid depth (all ranges 0)."""
    cfg = config or ScanConfig()
    intr = frame.intrinsics
    half_fov = math.atan2(max(intr.cx, intr.width - 1 - intr.cx) + 0.5, intr.fx)
    inc = 2.0 * half_fov / cfg.n_bins
    ranges = np.zeros(cfg.n_bins, dtype=np.float32)
    h = frame.depth.shape[0]
    r0 = round(cfg.rows[0] * h)
    r1 = max(r0 + 1, round(cfg.rows[1] * h))
    s = max(1, cfg.stride)
    z = np.asarray(frame.depth[r0:r1:s, ::s], dtype=np.float64)
    v, u = np.mgrid[r0:r1:s, 0 : frame.depth.shape[1] : s]
    ok = np.isfinite(z) & (z > 0)
    t = frame.mount.base_from_camera()
    sensor_z, top_slope = float(t[2, 3]), _top_slope(t, intr, r0)
    heights = np.zeros(cfg.n_bins, dtype=np.float32)
    extents = np.zeros(cfg.n_bins, dtype=np.float32)
    if not ok.any():
        return Scan(-half_fov + inc / 2, inc, 0.0, cfg.range_max_m, ranges, sensor_z,
                    top_slope, heights, extents)  # fmt: skip
    z = z[ok]
    pc = np.stack([(u[ok] - intr.cx) / intr.fx * z, (v[ok] - intr.cy) / intr.fy * z, z], axis=1)
    pb = pc @ t[:3, :3].T + t[:3, 3]
    rng_all = np.hypot(pb[:, 0], pb[:, 1])
    b_all = np.floor((np.arctan2(pb[:, 1], pb[:, 0]) + half_fov) / inc).astype(np.int64)
    in_fov = (b_all >= 0) & (b_all < cfg.n_bins) & (rng_all <= cfg.range_max_m)
    obst = in_fov & (pb[:, 2] >= cfg.min_height_m) & (pb[:, 2] <= cfg.max_height_m)
    if obst.any():
        best = np.full(cfg.n_bins, np.inf)
        np.minimum.at(best, b_all[obst], rng_all[obst])
        ranges = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
        extents, heights = _front(b_all[obst], rng_all[obst], pb[obst, 2], cfg.n_bins)
    if cfg.floor_free:
        floor = in_fov & (np.abs(pb[:, 2]) < cfg.min_height_m)
        if floor.any():
            far = np.zeros(cfg.n_bins)
            np.maximum.at(far, b_all[floor], rng_all[floor])
            ranges = np.where((ranges == 0) & (far > 0), -far, ranges).astype(np.float32)
    return Scan(-half_fov + inc / 2, inc, 0.0, cfg.range_max_m, ranges, sensor_z, top_slope,
                heights, extents)  # fmt: skip


def _front(
    b: npt.NDArray[np.int64], r: npt.NDArray[np.float64], z: npt.NDArray[np.float64], n: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Per bin the nearest obstacle's front: (its depth along the bin, m — the obstacle points
    from the nearest one on, without a gap over FRONT_GAP_M, up to MAX_EXTENT_M — and the height
    of its lowest point, m). A table top seen from above is as deep as the part of it in view;
    a wall's face has no depth. Sorting and segment reductions only (no ufunc.at loops: the
    agent shares its interpreter with the serial driver's threads)."""
    extents, heights = np.zeros(n, np.float32), np.zeros(n, np.float32)
    if len(b) == 0:
        return extents, heights
    order = np.argsort(b * 16.0 + np.minimum(r, 15.0), kind="stable")  # by bin, then range
    b, r, z = b[order], r[order], z[order]
    start = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
    near = np.repeat(r[start], np.diff(np.r_[start, len(b)]))
    # within a bin, the front ends at the first gap (or past the deepest extent)
    brk = np.r_[False, np.diff(r) > FRONT_GAP_M] | (r - near > MAX_EXTENT_M)
    brk[start] = False
    seg = np.cumsum(np.r_[True, b[1:] != b[:-1]])  # bin run id
    broken = np.maximum.accumulate(np.where(brk, seg, 0))  # the latest run with a break so far
    front = broken < seg
    fb, fr, fz = b[front], r[front], z[front]
    fs = np.flatnonzero(np.r_[True, fb[1:] != fb[:-1]])
    bins = fb[fs]
    extents[bins] = np.maximum.reduceat(fr, fs) - fr[fs]
    heights[bins] = np.minimum.reduceat(fz, fs)
    return extents, heights


def _top_slope(t: npt.NDArray[np.float64], intr: Intrinsics, row: int) -> float:
    """tan of the angle below the horizon of the band's upper edge (image row `row`'s top), the
    steepest over the row's width: the column at horizontal distance d was seen up to
    height - d * slope (a conservative bound; negative when the view reaches above the horizon)."""
    us = np.linspace(-0.5, intr.width - 0.5, 9)
    top = np.full_like(us, (row - 0.5 - intr.cy) / intr.fy)
    rays = np.stack([(us - intr.cx) / intr.fx, top, np.ones_like(us)])
    d = t[:3, :3] @ rays
    return float(np.max(-d[2] / np.hypot(d[0], d[1])))
