"""The robot's own occupancy estimate, frontier exploration and paths round what it saw (pure).

Light on purpose (numpy + OpenCV only; ~4 ms per scan, ~30 ms per frontier choice measured
here on a loaded x86 core):

- `ExploreGrid`: a log-odds grid (`resolution_m` cells, a fixed square of ±`half_extent_m` round
  the odometry origin, so memory is bounded: 240 × 240 float32 at the defaults) fed with the
  agent's own depth scans (`agent.scan.Scan`: > 0 a hit, < 0 free floor up to there, 0 no
  return); free only up to `cover_range_m` (2.5 m: where the segmentation still finds objects
  whole), so that "no frontier left" means every floor cell was seen from near enough. Beams
  are walked in half-cell steps, vectorised; each cell is updated at most once per scan.
  Bumps (`mark_blocked`) and the robot's own footprint (`mark_free`) are evidence too.
- `traversable()`: cells the base may drive through — not within `inflate_m` (base radius +
  margin) of an occupied cell; unknown cells count (the camera looks down and never sees the
  floor under and just around the base), known free ones are cheaper.
- `frontiers()`: known-free cells next to unknown ones, grouped into 8-connected clusters
  (cv2.connectedComponentsWithStats); clusters below `min_frontier_cells` are noise.
- `distances()` / `path_to()`: breadth-first path lengths from the robot over traversable cells
  (8-connected, cost 1 / √2 per step, unknown × `unknown_cost`), a Dijkstra on a bucketed queue;
  paths are shortened by line of sight over traversable cells.
- `next_goal()`: the reachable frontier cluster with the least path cost minus a size bonus —
  standing within 1 m of it, at the usable cell nearest the cluster's centroid, and turning
  through 360° shows the unknown beyond. None when no frontier is left (the room is covered) or
  none can be reached from a new spot.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from agent.scan import Scan

Pose = tuple[float, float, float]
XY = tuple[float, float]

L_FREE = -0.4
L_OCC = 0.85
L_MIN, L_MAX = -2.0, 3.5
FREE_BELOW = -0.3  # log-odds under which a cell counts as free
OCC_ABOVE = 0.6  # ... over which it counts as occupied


@dataclass(frozen=True)
class FrontierGoal:
    """A place to survey from: the cell (x, y m) and the path (waypoints, metres) to it, its
    path length (m) and the size of its frontier cluster (cells)."""

    x: float
    y: float
    path: tuple[XY, ...]
    length_m: float
    cluster_cells: int


class ExploreGrid:
    """Log-odds occupancy in the odometry frame; row along +y, column along +x."""

    def __init__(
        self,
        resolution_m: float = 0.1,
        half_extent_m: float = 12.0,
        inflate_m: float = 0.25,
        min_frontier_cells: int = 6,
        unknown_cost: float = 1.5,
        cover_range_m: float = 2.5,
    ) -> None:
        self.res = resolution_m
        self.half = half_extent_m
        self.n = round(2 * half_extent_m / resolution_m)
        self.logodds = np.zeros((self.n, self.n), dtype=np.float32)
        self.inflate_m = inflate_m
        self.min_frontier_cells = min_frontier_cells
        self.unknown_cost = unknown_cost
        self.cover_range_m = cover_range_m
        self.scans = 0

    # --- coordinates ---------------------------------------------------------------------------
    def cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of a point (may lie outside the grid)."""
        return math.floor((y + self.half) / self.res), math.floor((x + self.half) / self.res)

    def centre(self, rc: tuple[int, int]) -> XY:
        return (
            -self.half + (rc[1] + 0.5) * self.res,
            -self.half + (rc[0] + 0.5) * self.res,
        )

    def inside(self, rc: tuple[int, int]) -> bool:
        return 0 <= rc[0] < self.n and 0 <= rc[1] < self.n

    # --- evidence ------------------------------------------------------------------------------
    def integrate(self, pose: Pose, scan: Scan) -> None:
        """One depth scan taken at `pose` (ranges from the base centre, bearings in the base
        frame)."""
        r = np.asarray(scan.ranges, dtype=np.float64)
        ok = np.isfinite(r) & (r != 0.0)
        if not ok.any():
            return
        idx = np.nonzero(ok)[0]
        rr = np.abs(r[idx])
        hit = r[idx] > 0
        ang = pose[2] + scan.angle_min + idx * scan.angle_increment
        step = self.res / 2.0
        k = np.arange(math.ceil(float(rr.max()) / step) + 1) * step  # (S,)
        # free along each beam up to the return (a hit's own cell excluded), but never beyond
        # cover_range_m: farther floor was seen, but too far for the segmentation to find the
        # objects on it, so it stays a frontier worth driving to
        lim = np.minimum(np.where(hit, rr - self.res, rr), self.cover_range_m)
        mask = k[None, :] <= lim[:, None]
        d = np.broadcast_to(k[None, :], mask.shape)[mask]
        a = np.broadcast_to(ang[:, None], mask.shape)[mask]
        free = self._flat(pose[0] + d * np.cos(a), pose[1] + d * np.sin(a))
        hx = pose[0] + rr[hit] * np.cos(ang[hit])
        hy = pose[1] + rr[hit] * np.sin(ang[hit])
        occ = self._flat(hx, hy)
        flat = self.logodds.reshape(-1)
        free = np.setdiff1d(np.unique(free), occ)
        flat[free] = np.clip(flat[free] + L_FREE, L_MIN, L_MAX)
        occ = np.unique(occ)
        flat[occ] = np.clip(flat[occ] + L_OCC, L_MIN, L_MAX)
        self.scans += 1

    def _flat(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.intp]:
        row = np.floor((y + self.half) / self.res).astype(np.intp)
        col = np.floor((x + self.half) / self.res).astype(np.intp)
        keep = (row >= 0) & (row < self.n) & (col >= 0) & (col < self.n)
        return np.asarray(row[keep] * self.n + col[keep], dtype=np.intp)

    def _disc(self, x: float, y: float, radius: float) -> npt.NDArray[np.bool_]:
        r0, c0 = self.cell(x, y)
        math.ceil(radius / self.res)
        rows, cols = np.ogrid[: self.n, : self.n]
        return np.asarray(((rows - r0) ** 2 + (cols - c0) ** 2) * self.res**2 <= radius**2 + 1e-9)

    def mark_free(self, x: float, y: float, radius: float = 0.17) -> None:
        """The base stands here: its footprint is free."""
        m = self._disc(x, y, radius)
        self.logodds[m] = np.minimum(self.logodds[m], FREE_BELOW - 0.1)

    def mark_blocked(self, x: float, y: float, radius: float = 0.1) -> None:
        """Something the bumper touched (or a viewpoint found blocked) is here."""
        m = self._disc(x, y, radius)
        self.logodds[m] = np.maximum(self.logodds[m], OCC_ABOVE + 0.4)

    # --- queries -------------------------------------------------------------------------------
    def occupied(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.logodds > OCC_ABOVE)

    def free(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.logodds < FREE_BELOW)

    def unknown(self) -> npt.NDArray[np.bool_]:
        return ~(self.occupied() | self.free())

    def traversable(self) -> npt.NDArray[np.bool_]:
        occ = self.occupied().astype(np.uint8)
        k = math.ceil(self.inflate_m / self.res)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        return np.asarray(cv2.dilate(occ, kernel) == 0)

    def is_traversable(self, x: float, y: float, trav: npt.NDArray[np.bool_] | None = None) -> bool:
        rc = self.cell(x, y)
        t = self.traversable() if trav is None else trav
        return self.inside(rc) and bool(t[rc])

    def frontiers(self) -> list[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]]:
        """Frontier clusters (rows, cols) of at least `min_frontier_cells` cells."""
        free = self.free()
        unk = self.unknown().astype(np.uint8)
        near_unknown = cv2.dilate(unk, np.ones((3, 3), np.uint8)) > 0
        front = (free & near_unknown).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(front, connectivity=8)
        out = []
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] >= self.min_frontier_cells:
                rows, cols = np.nonzero(labels == i)
                out.append((rows.astype(np.intp), cols.astype(np.intp)))
        return out

    def distances(
        self, start: XY, trav: npt.NDArray[np.bool_] | None = None
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.intp]]:
        """Path cost (m) from `start` to every cell over traversable cells (inf: unreachable)
        and each cell's predecessor (flat index, -1 none). The start cell itself is always
        allowed (the base stands there)."""
        t = self.traversable() if trav is None else trav
        t = t.copy()
        n = self.n
        s = self.cell(*start)
        dist = np.full(n * n, np.inf)
        prev = np.full(n * n, -1, dtype=np.intp)
        if not self.inside(s):
            return dist.reshape(n, n), prev
        t[s] = True
        # only inside the known part of the grid (plus a margin): the rest is never a goal, and
        # a search over the whole square would cost ~5x more
        # the base stands at the start: cells round it that are not themselves occupied are
        # usable even when inflation would forbid them (e.g. just after backing off a bump)
        t |= self._disc(*start, self.inflate_m) & ~self.occupied()
        known = ~self.unknown()
        known[s] = True
        rows, cols = np.nonzero(known)
        pad = max(5, math.ceil(self.inflate_m / self.res) + 2)
        win = np.zeros_like(t)
        win[max(rows.min() - pad, 0) : rows.max() + pad + 1,
            max(cols.min() - pad, 0) : cols.max() + pad + 1] = True  # fmt: skip
        t &= win
        cost = np.where(self.free(), 1.0, self.unknown_cost).reshape(-1) * self.res
        tf = t.reshape(-1)
        s0 = s[0] * n + s[1]
        dist[s0] = 0.0
        heap: list[tuple[float, int]] = [(0.0, s0)]
        steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
                 (-1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)),
                 (1, -1, math.sqrt(2)), (1, 1, math.sqrt(2))]  # fmt: skip
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist[u]:
                continue
            ur, uc = divmod(u, n)
            for dr, dc, w in steps:
                vr, vc = ur + dr, uc + dc
                if 0 <= vr < n and 0 <= vc < n:
                    v = vr * n + vc
                    if tf[v]:
                        nd = d + w * float(cost[v])
                        if nd < dist[v]:
                            dist[v] = nd
                            prev[v] = u
                            heapq.heappush(heap, (nd, v))
        return dist.reshape(n, n), prev

    def _line_clear(self, a: tuple[int, int], b: tuple[int, int], t: npt.NDArray[np.bool_]) -> bool:
        k = max(abs(b[0] - a[0]), abs(b[1] - a[1]), 1) * 2
        rs = np.rint(np.linspace(a[0], b[0], k + 1)).astype(np.intp)
        cs = np.rint(np.linspace(a[1], b[1], k + 1)).astype(np.intp)
        return bool(t[rs, cs].all())

    def path_from(
        self, prev: npt.NDArray[np.intp], goal: tuple[int, int], trav: npt.NDArray[np.bool_]
    ) -> tuple[XY, ...]:
        """Waypoints (metres) from the distances' start to `goal`, shortened by line of sight;
        the start is not included, the goal is the last."""
        n = self.n
        cells = []
        u = goal[0] * n + goal[1]
        while u >= 0:
            cells.append(divmod(int(u), n))
            u = int(prev[u])
        cells.reverse()
        if len(cells) <= 1:
            return (self.centre(goal),)
        t = trav.copy()
        t[cells[0]] = True
        out = []
        i = 0
        while i < len(cells) - 1:
            j = len(cells) - 1
            while j > i + 1 and not self._line_clear(cells[i], cells[j], t):
                j -= 1
            out.append(self.centre(cells[j]))
            i = j
        return tuple(out)

    def path_to(self, start: XY, goal: XY) -> tuple[tuple[XY, ...], float] | None:
        """Waypoints and path cost (m) from start to goal over traversable cells, or None when
        the goal is not reachable (or not traversable itself)."""
        trav = self.traversable()
        g = self.cell(*goal)
        if not self.inside(g) or not trav[g]:
            return None
        dist, prev = self.distances(start, trav)
        if not math.isfinite(dist[g]):
            return None
        return self.path_from(prev, g, trav), float(dist[g])

    def next_goal(
        self,
        here: XY,
        size_bonus_m: float = 0.02,
        reach_m: float = 1.0,
        visited: tuple[XY, ...] = (),
    ) -> FrontierGoal | None:
        """The frontier to survey next (see the module doc), or None when none is reachable.

        The robot need not stand on the frontier: any traversable, reachable cell within
        `reach_m` of the cluster will do (the camera sees 0.6-2.5 m ahead), the one nearest the
        cluster's centroid — so frontiers hugging a wall or an object still get a goal. A goal
        within 0.5 m of a station already turned at (`visited`) or of the robot is not chosen
        again: what a turn there could show, it showed."""
        fronts = self.frontiers()
        if not fronts:
            return None
        trav = self.traversable()
        dist, prev = self.distances(here, trav)
        usable = np.isfinite(dist) & trav
        k = max(1, round(reach_m / self.res))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
        rows_all, cols_all = np.mgrid[: self.n, : self.n]
        done = [self.cell(*here), *(self.cell(*v) for v in visited)]
        near_done = np.zeros_like(usable)
        r_done = round(0.5 / self.res)
        for r0, c0 in done:
            near_done[max(r0 - r_done, 0) : r0 + r_done + 1,
                      max(c0 - r_done, 0) : c0 + r_done + 1] = True  # fmt: skip
        best: tuple[float, tuple[int, int], int] | None = None
        for rows, cols in fronts:
            mask = np.zeros((self.n, self.n), np.uint8)
            mask[rows, cols] = 1
            cand = (cv2.dilate(mask, kernel) > 0) & usable & ~near_done
            if not cand.any():
                continue
            cr, cc = rows.mean(), cols.mean()
            d2 = np.where(cand, (rows_all - cr) ** 2 + (cols_all - cc) ** 2, np.inf)
            flat = int(np.argmin(d2))
            rc = (flat // self.n, flat % self.n)
            score = float(dist[rc]) - size_bonus_m * len(rows)
            if best is None or score < best[0]:
                best = (score, rc, len(rows))
        if best is None:
            return None
        _, rc, size = best
        path = self.path_from(prev, rc, trav)
        x, y = self.centre(rc)
        return FrontierGoal(x, y, path, float(dist[rc]), size)

    def known_area_m2(self) -> float:
        return float((~self.unknown()).sum()) * self.res**2
