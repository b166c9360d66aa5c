"""2D occupancy grid (log-odds) from depth-derived scans and the poses they were taken from.

Cells are `resolution_m` squares; array index [row, col] with row along +y and col along +x, cell
(0, 0)'s lower-left corner at `origin` (metres, map frame). Each scan marks the cells its beams
cross as free (log-odds `miss`) and the cell of a return as occupied (`hit`), each cell at most
once per scan, clamped to [lo, hi]. A range of 0 / NaN / below range_min is "no return" (beam
skipped); a range >= range_max means "free up to range_max, nothing hit"; a negative range -d
(the agent's floor-only bins, `agent.scan`) means "free floor seen up to d, nothing hit". A hit
also occupies `thickness_m` beyond it along the beam (the obstacle's depth). The grid grows to
cover new scans up to `max_side` cells a side; a scan reaching beyond, or needing more than
MAX_SAMPLES ray points, is refused (ScanError): a wild pose or a hostile scan cannot allocate
unbounded memory or hold the writer for long. Only the scan's bounding window is touched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from edge_server.errors import ScanError
from edge_server.map.localisation import Pose2D

F64 = npt.NDArray[np.float64]
MAX_BEAMS = 8192
MAX_RANGE_M = 100.0
MAX_SENSOR_OFFSET_M = 10.0
MAX_SLOPE = 100.0
MAX_EXTENT_M = 2.0
CHUNK_SAMPLES = 1 << 18
# ray points per scan (half-cell steps): 2048 beams of 50 m at 5 cm cells; a Kinect-band scan
# (640 beams, 3.5 m) needs ~90 000
MAX_SAMPLES = 4_200_000
# obstacle depth of the inverse sensor model: chosen with `python -m edge_server.eval.grid`
# on the shipped `tables` and `learning` worlds (0 / 0.1 / 0.2 / 0.3 / 0.4 m), scored on `demo`
DEFAULT_THICKNESS_M = 0.3


@dataclass(frozen=True)
class Scan:
    """A planar scan: bearings angle_min + i * angle_increment (rad, base frame) from the sensor
    at (sensor_x, sensor_y) m in the base frame, ranges in metres (0 = no return)."""

    pose: Pose2D
    sensor_x: float
    sensor_y: float
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: tuple[float, ...]
    # column model (optional; a planar laser leaves them 0 / empty): the sensor's height above
    # the floor (m), the upper limit of its view (at horizontal distance d it saw up to
    # sensor_z - d * top_slope m), and per range > 0 the height of the lowest obstacle point
    # at that range (m, 0 = unknown)
    sensor_z: float = 0.0
    top_slope: float = 0.0
    heights: tuple[float, ...] = ()
    # per range > 0 the observed depth of its obstacle along the beam (m; 0 = unknown): the
    # hit occupies range .. range + extent, then the grid's thickness beyond
    extents: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        head = (self.sensor_x, self.sensor_y, self.angle_min, self.angle_increment)
        if not all(math.isfinite(v) for v in (*head, self.range_min, self.range_max)):
            raise ScanError("scan geometry has non-finite fields")
        if max(abs(self.sensor_x), abs(self.sensor_y)) > MAX_SENSOR_OFFSET_M:
            raise ScanError(f"sensor offset beyond {MAX_SENSOR_OFFSET_M} m")
        if not 0.0 <= self.range_min < self.range_max <= MAX_RANGE_M:
            raise ScanError(f"bad range limits [{self.range_min}, {self.range_max}] m")
        if not 0 < len(self.ranges) <= MAX_BEAMS:
            raise ScanError(f"scan has {len(self.ranges)} ranges, need 1..{MAX_BEAMS}")
        if len(self.ranges) > 1 and not 0.0 < abs(self.angle_increment) <= math.pi:
            raise ScanError(f"bad angle increment {self.angle_increment} rad")
        if not (math.isfinite(self.sensor_z) and 0.0 <= self.sensor_z <= MAX_SENSOR_OFFSET_M):
            raise ScanError(f"sensor height {self.sensor_z} m outside [0, {MAX_SENSOR_OFFSET_M}]")
        if not (math.isfinite(self.top_slope) and abs(self.top_slope) <= MAX_SLOPE):
            raise ScanError(f"top slope {self.top_slope} outside [-{MAX_SLOPE}, {MAX_SLOPE}]")
        if self.heights and len(self.heights) != len(self.ranges):
            raise ScanError(f"{len(self.heights)} heights for {len(self.ranges)} ranges")
        if self.heights and not all(0.0 <= h <= MAX_SENSOR_OFFSET_M for h in self.heights):
            raise ScanError(f"obstacle heights outside [0, {MAX_SENSOR_OFFSET_M}] m (or NaN)")
        if self.extents and len(self.extents) != len(self.ranges):
            raise ScanError(f"{len(self.extents)} extents for {len(self.ranges)} ranges")
        if self.extents and not all(0.0 <= e <= MAX_EXTENT_M for e in self.extents):
            raise ScanError(f"obstacle extents outside [0, {MAX_EXTENT_M}] m (or NaN)")

    @classmethod
    def from_lcm(cls, msg: Any) -> Scan:
        """From a `scan_t`; the ranges array is trusted only up to its real length."""
        ranges = tuple(float(r) for r in msg.ranges)
        if int(msg.n_ranges) != len(ranges):
            raise ScanError(f"n_ranges {msg.n_ranges} != {len(ranges)} ranges")
        heights = tuple(float(h) for h in msg.heights)
        extents = tuple(float(e) for e in msg.extents)
        if len(heights) != len(ranges) or len(extents) != len(ranges):
            raise ScanError(f"{len(heights)} heights, {len(extents)} extents, {len(ranges)} ranges")
        try:
            pose = Pose2D.from_lcm(msg.pose)
        except Exception as e:
            raise ScanError(f"scan pose: {e}") from e
        return cls(
            pose,
            float(msg.sensor_x),
            float(msg.sensor_y),
            float(msg.angle_min),
            float(msg.angle_increment),
            float(msg.range_min),
            float(msg.range_max),
            ranges,
            float(msg.sensor_z),
            float(msg.top_slope),
            heights if any(heights) else (),
            extents if any(extents) else (),
        )


def beams(scan: Scan) -> tuple[F64, F64, npt.NDArray[np.bool_], F64, F64]:
    """(sensor origin (2,), beam end points (N, 2), hit mask (N,), obstacle heights (N,) and
    extents (N,), 0 = unknown) in the map frame for the beams that carry information."""
    raw = np.asarray(scan.ranges, dtype=np.float64)
    ang = scan.angle_min + scan.angle_increment * np.arange(len(raw))
    r = np.abs(raw)  # negative: free floor up to -r, no hit
    valid = np.isfinite(r) & (r >= max(scan.range_min, 1e-6))
    hit = valid & (raw > 0) & (r < scan.range_max)
    r = np.minimum(np.where(valid, r, 0.0), scan.range_max)[valid]
    ang = ang[valid]
    n = len(r)
    heights = np.asarray(scan.heights, dtype=np.float64)[valid] if scan.heights else np.zeros(n)
    extents = np.asarray(scan.extents, dtype=np.float64)[valid] if scan.extents else np.zeros(n)
    p = scan.pose
    c, s = math.cos(p.theta), math.sin(p.theta)
    origin = np.array(
        (p.x + c * scan.sensor_x - s * scan.sensor_y, p.y + s * scan.sensor_x + c * scan.sensor_y)
    )
    world = ang + p.theta
    ends = origin + r[:, None] * np.stack((np.cos(world), np.sin(world)), axis=1)
    return origin, ends, hit[valid], heights, extents


def ray_samples(origin: F64, ends: F64, step: float) -> F64:
    """Points every `step` metres from `origin` towards each end, excluding the end itself."""
    if len(ends) == 0:
        return np.zeros((0, 2))
    d = ends - origin
    length = np.hypot(d[:, 0], d[:, 1])
    n = np.maximum(np.ceil(length / step).astype(np.int64), 1)
    beam = np.repeat(np.arange(len(ends)), n)
    start = np.cumsum(n) - n
    k = np.arange(int(n.sum())) - np.repeat(start, n)
    t = k / n[beam]
    out: F64 = origin + d[beam] * t[:, None]
    return out


class OccupancyGrid:
    """A growing log-odds grid for one map frame."""

    def __init__(
        self,
        resolution_m: float = 0.05,
        *,
        hit: float = 0.85,
        miss: float = -0.4,
        lo: float = -4.0,
        hi: float = 4.0,
        max_side: int = 4000,
        margin_m: float = 2.0,
        thickness_m: float = DEFAULT_THICKNESS_M,
    ) -> None:
        if not 0.005 <= resolution_m <= 1.0:
            raise ScanError(f"grid resolution must be in [0.005, 1] m, got {resolution_m}")
        self.resolution_m = float(resolution_m)
        self.hit, self.miss, self.lo, self.hi = hit, miss, lo, hi
        self.max_side, self.margin_m = max_side, margin_m
        if not 0.0 <= thickness_m <= 1.0:
            raise ScanError(f"obstacle thickness must be in [0, 1] m, got {thickness_m}")
        self.thickness_m = float(thickness_m)
        self.origin = (0.0, 0.0)
        self.logodds: npt.NDArray[np.float32] = np.zeros((0, 0), dtype=np.float32)
        # the column model: per cell the lowest height (m) at which an obstacle was hit while
        # the cell has been occupied; 0 = no height known (any miss applies)
        self.obstacle_z: npt.NDArray[np.float32] = np.zeros((0, 0), dtype=np.float32)
        self.n_scans = 0

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.logodds.shape[0]), int(self.logodds.shape[1]))

    def copy(self) -> OccupancyGrid:
        """An independent copy (readers render copies, not the grid the writer updates)."""
        g = OccupancyGrid(self.resolution_m, hit=self.hit, miss=self.miss, lo=self.lo,
                          hi=self.hi, max_side=self.max_side, margin_m=self.margin_m,
                          thickness_m=self.thickness_m)  # fmt: skip
        g.origin, g.logodds, g.n_scans = self.origin, self.logodds.copy(), self.n_scans
        g.obstacle_z = self.obstacle_z.copy()
        return g

    def restore(
        self,
        origin: tuple[float, float],
        logodds: npt.NDArray[np.float32],
        obstacle_z: npt.NDArray[np.float32] | None = None,
    ) -> None:
        """Replace the content (e.g. from a stored snapshot; without obstacle heights every
        cell's is unknown)."""
        if logodds.ndim != 2 or max(logodds.shape) > self.max_side:
            raise ScanError(f"bad grid snapshot of shape {logodds.shape}")
        if obstacle_z is not None and obstacle_z.shape != logodds.shape:
            raise ScanError(f"obstacle heights {obstacle_z.shape} != grid {logodds.shape}")
        self.origin = (float(origin[0]), float(origin[1]))
        self.logodds = np.clip(logodds.astype(np.float32), self.lo, self.hi)
        z = np.zeros(logodds.shape, np.float32) if obstacle_z is None else obstacle_z
        self.obstacle_z = np.clip(np.nan_to_num(z.astype(np.float32)), 0.0, MAX_SENSOR_OFFSET_M)

    def _ensure(self, lo_xy: F64, hi_xy: F64) -> None:
        """Grow so that the box [lo_xy, hi_xy] (metres) lies inside, plus a margin."""
        res, (ox, oy) = self.resolution_m, self.origin
        h, w = self.shape
        if h and w:
            inside = lo_xy[0] >= ox and lo_xy[1] >= oy
            inside = inside and hi_xy[0] < ox + w * res and hi_xy[1] < oy + h * res
            if inside:
                return
            lo = np.minimum(lo_xy - self.margin_m, (ox, oy))
            hi = np.maximum(hi_xy + self.margin_m, (ox + w * res, oy + h * res))
        else:
            lo, hi = lo_xy - self.margin_m, hi_xy + self.margin_m
        # keep the old cell boundaries: shift the origin by whole cells
        base = np.array((ox, oy)) if h and w else np.floor(lo / res) * res
        c0 = np.floor((lo - base) / res).astype(np.int64)
        c1 = np.floor((hi - base) / res).astype(np.int64) + 1  # the cell holding `hi`
        nw, nh = int(c1[0] - c0[0]), int(c1[1] - c0[1])
        if max(nw, nh) > self.max_side:
            raise ScanError(
                f"scan would grow the grid to {nw}x{nh} cells (max {self.max_side} a side)"
            )
        grown = np.zeros((nh, nw), dtype=np.float32)
        grown_z = np.zeros((nh, nw), dtype=np.float32)
        if h and w:
            r0, k0 = int(-c0[1]), int(-c0[0])
            grown[r0 : r0 + h, k0 : k0 + w] = self.logodds
            grown_z[r0 : r0 + h, k0 : k0 + w] = self.obstacle_z
        self.logodds, self.obstacle_z = grown, grown_z
        self.origin = (float(base[0] + c0[0] * res), float(base[1] + c0[1] * res))

    def cells(self, xy: F64) -> npt.NDArray[np.int64]:
        """(N, 2) metres -> (N, 2) [row, col] indices (may be out of range)."""
        ox, oy = self.origin
        col = np.floor((xy[:, 0] - ox) / self.resolution_m).astype(np.int64)
        row = np.floor((xy[:, 1] - oy) / self.resolution_m).astype(np.int64)
        return np.stack((row, col), axis=1)

    def integrate(self, scan: Scan) -> int:
        """Add one scan; returns the number of beams used. Raises ScanError if it reaches beyond
        the maximum grid size (nothing changes then).

        The column model: a scan with a sensor height saw, at horizontal distance d from the
        sensor, the column up to `sensor_z - d * top_slope`. A miss clears an occupied cell only
        if it saw up to the height of the cell's lowest obstacle point: the floor seen under a
        table's top from afar does not clear the top seen from close by."""
        origin, ends, hit, heights, extents = beams(scan)
        if len(ends) == 0:
            self.n_scans += 1
            return 0
        step = self.resolution_m * 0.5
        per_beam = np.hypot(*(ends - origin).T) / step + 1.0
        if per_beam.sum() > MAX_SAMPLES:
            raise ScanError(
                f"scan needs {int(per_beam.sum())} ray points at {self.resolution_m} m cells, "
                f"more than {MAX_SAMPLES}"
            )
        hits, hit_z = ends[hit], heights[hit]
        depth = np.maximum(extents[hit], self.thickness_m)
        if len(hits) and depth.max() > 0:
            # the obstacle's depth: a return occupies the cells along the beam over the depth
            # the scan saw (a table top seen from above) and then thickness_m (the inverse
            # sensor model's obstacle depth: the far side of what was seen from one side)
            d = hits - origin
            u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
            n_k = np.floor(depth / step + 1e-9).astype(np.int64) + 1
            beam = np.repeat(np.arange(len(hits)), n_k)
            k = (np.arange(int(n_k.sum())) - np.repeat(np.cumsum(n_k) - n_k, n_k)) * step
            hits = hits[beam] + u[beam] * k[:, None]
            hit_z = hit_z[beam]
        pts = np.vstack((origin[None, :], ends, hits))
        self._ensure(pts.min(axis=0), pts.max(axis=0))
        # work on the scan's bounding window only: every ray point lies inside it
        (r0, c0), (r1, c1) = self.cells(np.vstack((pts.min(axis=0), pts.max(axis=0))))
        win = self.logodds[r0 : r1 + 1, c0 : c1 + 1]
        wz = self.obstacle_z[r0 : r1 + 1, c0 : c1 + 1]
        column = scan.sensor_z > 0
        # per cell the nearest ray point's distance from the sensor (the best-seen column)
        near = np.full(win.shape, np.inf)
        # bounded memory: trace at most ~CHUNK_SAMPLES ray points at a time
        cuts = np.arange(1, 1 + int(per_beam.sum() // CHUNK_SAMPLES)) * CHUNK_SAMPLES
        for chunk in np.split(ends, np.searchsorted(np.cumsum(per_beam), cuts)):
            if len(chunk):
                xy = ray_samples(origin, chunk, step)
                rc = self.cells(xy) - (r0, c0)
                if column:
                    np.minimum.at(near, (rc[:, 0], rc[:, 1]), np.hypot(*(xy - origin).T))
                else:
                    near[rc[:, 0], rc[:, 1]] = 0.0
        free = np.isfinite(near)
        if column:
            seen_up_to = scan.sensor_z - near * scan.top_slope
            free &= (wz <= 0) | (seen_up_to >= wz)
        occ = np.zeros(win.shape, dtype=bool)
        low = np.full(win.shape, np.inf)
        rc = self.cells(hits) - (r0, c0)
        occ[rc[:, 0], rc[:, 1]] = True
        np.minimum.at(low, (rc[:, 0], rc[:, 1]), hit_z)
        # a cell occupied before keeps its lowest obstacle height; a newly occupied one takes
        # this scan's (0 when the scan has none: any miss clears it again)
        wz[occ] = np.where(win[occ] > 0, np.minimum(wz[occ], low[occ]), low[occ])
        win[free & ~occ] += self.miss
        win[occ] += self.hit
        np.clip(win, self.lo, self.hi, out=win)
        wz[win <= 0] = 0.0  # no longer occupied: its height evidence is gone
        self.n_scans += 1
        return len(ends)

    def probabilities(self) -> npt.NDArray[np.float64]:
        """Occupancy probability per cell in [0, 1]; 0.5 = unknown."""
        out: npt.NDArray[np.float64] = 1.0 / (1.0 + np.exp(-self.logodds.astype(np.float64)))
        return out

    def to_image(self, saturate: float = 1.2) -> npt.NDArray[np.uint8]:
        """Grey display image, north up (row 0 = largest y): unknown 128, log-odds <= -saturate
        white (free), >= +saturate black (occupied), linear between (one miss reads as light
        grey, one hit as dark grey). `probabilities()` holds the numbers."""
        grey = 128.0 - np.clip(self.logodds, -saturate, saturate) * (127.0 / saturate)
        img = np.round(grey).astype(np.uint8)
        out: npt.NDArray[np.uint8] = img[::-1].copy()
        return out
