"""Object candidates in the odometry frame, merged across sightings (pure).

A sighting is a cluster centroid transformed from the base frame by the robot pose at capture.
Sightings within `merge_radius_m` (horizontally) of a candidate merge into it (running mean);
a candidate seen at least `min_sightings` times is worth a visit.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

Pose = tuple[float, float, float]


def odom_from_base(pose: Pose, p_base: npt.ArrayLike) -> tuple[float, float, float]:
    """A base-frame point (x forward, y left, z up; metres) in the odometry frame."""
    x, y, th = pose
    p = np.asarray(p_base, dtype=np.float64)
    c, s = math.cos(th), math.sin(th)
    return (x + c * p[0] - s * p[1], y + s * p[0] + c * p[1], float(p[2]))


@dataclass
class Candidate:
    """An object candidate: id, position (x, y, z metres, odometry frame; running mean of its
    sightings), number of sightings, mean cluster size (points), where it stands and its size
    (base-frame extent, metres; running mean of its sightings: what the viewpoint planner uses)."""

    object_id: int
    xyz: tuple[float, float, float]
    sightings: int = 1
    n_points: float = 0.0
    support: str = "floor"
    extent_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def horizontal_distance(self, xy: tuple[float, float]) -> float:
        return math.hypot(self.xyz[0] - xy[0], self.xyz[1] - xy[1])


@dataclass
class CandidateMap:
    """Candidates found so far; `add` merges a sighting into the nearest one within the radius."""

    merge_radius_m: float
    candidates: list[Candidate] = field(default_factory=list)
    _next_id: int = 1

    def add(
        self,
        xyz: tuple[float, float, float],
        n_points: int = 0,
        support: str = "floor",
        extent_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> Candidate:
        best: Candidate | None = None
        best_d = self.merge_radius_m
        for c in self.candidates:
            d = c.horizontal_distance((xyz[0], xyz[1]))
            if d <= best_d:
                best, best_d = c, d
        if best is None:
            best = Candidate(self._next_id, xyz, 1, float(n_points), support, extent_m)
            self._next_id += 1
            self.candidates.append(best)
            return best
        k = best.sightings
        best.xyz = tuple((a * k + b) / (k + 1) for a, b in zip(best.xyz, xyz, strict=True))  # type: ignore[assignment]
        best.n_points = (best.n_points * k + n_points) / (k + 1)
        best.extent_m = tuple(  # type: ignore[assignment]
            (a * k + b) / (k + 1) for a, b in zip(best.extent_m, extent_m, strict=True)
        )
        best.sightings = k + 1
        return best

    def confirmed(self, min_sightings: int) -> list[Candidate]:
        """Candidates seen at least `min_sightings` times, in order of discovery."""
        return [c for c in self.candidates if c.sightings >= min_sightings]


def visit_order(cands: list[Candidate], start_xy: tuple[float, float]) -> list[Candidate]:
    """Greedy nearest-next tour from the start position."""
    left = list(cands)
    out: list[Candidate] = []
    here = start_xy
    while left:
        nxt = min(left, key=lambda c: c.horizontal_distance(here))
        left.remove(nxt)
        out.append(nxt)
        here = (nxt.xyz[0], nxt.xyz[1])
    return out


def path_length(order: list[int], start_cost: list[float], cost: list[list[float]]) -> float:
    """Length of the open path start -> order[0] -> order[1] -> ... (metres)."""
    if not order:
        return 0.0
    total = start_cost[order[0]]
    for a, b in itertools.pairwise(order):
        total += cost[a][b]
    return total


def tour_order(start_cost: list[float], cost: list[list[float]]) -> list[int]:
    """A short open tour over n places from the robot (pure, documented heuristic): nearest
    neighbour from the start by path cost, then 2-opt (reverse any stretch that shortens the
    path) until no reversal helps. cost[i][j]: path cost from place i to j (metres, may be
    asymmetric; reversal is judged on the full path length, so it stays correct); start_cost[j]:
    from the robot to place j. With the n <= 15 objects of a room 2-opt is within a few per
    cent of the optimum on planar instances and costs < 1 ms here."""
    n = len(start_cost)
    left = set(range(n))
    order: list[int] = []
    here = -1
    while left:
        nxt = min(left, key=lambda j: start_cost[j] if here < 0 else cost[here][j])
        left.remove(nxt)
        order.append(nxt)
        here = nxt
    best = path_length(order, start_cost, cost)
    improved = True
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                cand = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
                length = path_length(cand, start_cost, cost)
                if length < best - 1e-9:
                    order, best, improved = cand, length, True
    return order
