"""Numba kernels for ESF: the voxel grid fill and the 3D Bresenham line walks (the hot loop).

Kept apart from `esf.py` so the pure-numpy part stays readable and only these two small loops
are JIT-compiled (``cache=True``: compiled once per machine, then loaded from ``__pycache__``).
Semantics follow PCL's ``ESFEstimation::voxelize9`` and ``ESFEstimation::lci``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

GRID = 64
"""Voxels along each axis of the ESF grid."""


@njit(cache=True, nogil=True)
def fill_grid(cells: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Mark the 3x3x3 neighbourhood of every occupied cell in a 64³ uint8 grid (1 = object).

    cells: (N, 3) int32 voxel indices in [0, 63].
    """
    lut = np.zeros((GRID, GRID, GRID), dtype=np.uint8)
    for k in range(cells.shape[0]):
        cx, cy, cz = cells[k, 0], cells[k, 1], cells[k, 2]
        for dx in range(-1, 2):
            xi = cx + dx
            if xi < 0 or xi >= GRID:
                continue
            for dy in range(-1, 2):
                yi = cy + dy
                if yi < 0 or yi >= GRID:
                    continue
                for dz in range(-1, 2):
                    zi = cz + dz
                    if 0 <= zi < GRID:
                        lut[xi, yi, zi] = 1
    return lut


@njit(cache=True, nogil=True, inline="always")
def _walk(
    flat: np.ndarray, idx: int, major: int, step: int, a1: int, step1: int, a2: int, step2: int
) -> int:  # pragma: no cover - compiled
    """One Bresenham walk over the flattened grid; returns the inside voxels visited.

    major: |d| along the dominant axis; step/step1/step2: signed flat-index strides of the
    dominant and the two minor axes; a1/a2: |d| along the minor axes.
    """
    e1 = 2 * a1 - major
    e2 = 2 * a2 - major
    hits = 0
    for _ in range(1, major):
        hits += flat[idx]
        if e1 > 0:
            idx += step1
            e1 -= 2 * major
        if e2 > 0:
            idx += step2
            e2 -= 2 * major
        e1 += 2 * a1
        e2 += 2 * a2
        idx += step
    return int(hits + flat[idx])


_PI_2 = np.pi / 2.0


@njit(cache=True, nogil=True, inline="always")
def _line(
    flat: np.ndarray, cells: np.ndarray, a: int, b: int
) -> tuple[int, int]:  # pragma: no cover
    """(inside, visited) of the walk from point a's voxel to point b's (see `walk_lines`)."""
    sx, sy = GRID * GRID, GRID
    d0 = cells[b, 0] - cells[a, 0]
    d1 = cells[b, 1] - cells[a, 1]
    d2 = cells[b, 2] - cells[a, 2]
    a0, a1, a2 = abs(d0), abs(d1), abs(d2)
    t0 = -sx if d0 < 0 else sx
    t1 = -sy if d1 < 0 else sy
    t2 = -1 if d2 < 0 else 1
    idx = cells[a, 0] * sx + cells[a, 1] * sy + cells[a, 2]
    if a0 >= a1 and a0 >= a2:
        return _walk(flat, idx, a0, t0, a1, t1, a2, t2), max(a0, 1)
    if a1 >= a0 and a1 >= a2:
        return _walk(flat, idx, a1, t1, a0, t0, a2, t2), a1
    return _walk(flat, idx, a2, t2, a1, t1, a0, t0), a2


@njit(cache=True, nogil=True)
def walk_lines(
    lut: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Walk each line voxel by voxel and count the voxels visited and those inside the object.

    As PCL's ``lci``: the walk starts in the start voxel, steps along the dominant axis
    |d|-1 times (visiting one voxel before each step) and then visits the voxel it stands in,
    so a line visits max(|dx|, |dy|, |dz|, 1) voxels. Dominant axis ties go x, then y; the minor
    axes step when their error term is positive (PCL's update order).

    starts, ends: (M, 3) int32 voxel indices in [0, 63]. Returns (inside, visited), each (M,) int32.
    """
    flat = lut.ravel()
    sx, sy = GRID * GRID, GRID
    m = starts.shape[0]
    inside = np.empty(m, dtype=np.int32)
    visited = np.empty(m, dtype=np.int32)
    for k in range(m):
        d0 = ends[k, 0] - starts[k, 0]
        d1 = ends[k, 1] - starts[k, 1]
        d2 = ends[k, 2] - starts[k, 2]
        a0, a1, a2 = abs(d0), abs(d1), abs(d2)
        t0 = -sx if d0 < 0 else sx
        t1 = -sy if d1 < 0 else sy
        t2 = -1 if d2 < 0 else 1
        idx = starts[k, 0] * sx + starts[k, 1] * sy + starts[k, 2]
        if a0 >= a1 and a0 >= a2:
            inside[k] = _walk(flat, idx, a0, t0, a1, t1, a2, t2)
            visited[k] = max(a0, 1)
        elif a1 >= a0 and a1 >= a2:
            inside[k] = _walk(flat, idx, a1, t1, a0, t0, a2, t2)
            visited[k] = a1
        else:
            inside[k] = _walk(flat, idx, a2, t2, a1, t1, a0, t0)
            visited[k] = a2
    return inside, visited


@njit(cache=True, nogil=True, inline="always")
def _rbin(x: float) -> int:  # pragma: no cover - compiled
    """pcl_round(x * 63) for x in [0, 1], clipped into 0..63."""
    return min(max(int(np.floor(x * 63.0 + 0.5)), 0), 63)


@njit(cache=True, nogil=True)
def triple_histograms(
    local: np.ndarray,
    cells: np.ndarray,
    idx: np.ndarray,
    heron: np.ndarray,
    lut: np.ndarray,
    groups: int,
) -> np.ndarray:  # pragma: no cover - compiled
    """Unweighted ESF block histograms (groups, 10, 64) of the accepted triples.

    local: (N, 3) float64 points scaled into radius 32; cells: (N, 3) int32 their voxels;
    idx: (T, 3) int64 triples; heron: (T,) Heron products; lut: the filled 64³ grid.
    Triple t belongs to group t * groups // T.
    Blocks: A3 in/out/mix, D3 in/out/mix, D2 in/out/mix, mixed-line ratio (PCL's order).
    """
    t_n = idx.shape[0]
    flat = lut.ravel()
    # pass 1: the D2 and D3 maxima (squared distances: sqrt is monotonic, so the max is exact)
    max_sq = 0.0
    maxd3 = 0.0
    for t in range(t_n):
        for k in range(3):
            a = idx[t, 0] if k < 2 else idx[t, 1]
            b = idx[t, 1] if k == 0 else idx[t, 2]
            dx = local[b, 0] - local[a, 0]
            dy = local[b, 1] - local[a, 1]
            dz = local[b, 2] - local[a, 2]
            max_sq = max(max_sq, dx * dx + dy * dy + dz * dz)
        maxd3 = max(maxd3, np.sqrt(np.sqrt(heron[t])))
    maxd2 = np.sqrt(max_sq)
    # pass 2: walk the three lines of each triple and bin, without intermediate arrays
    hist = np.zeros((groups, 10, 64))
    ins3 = np.empty(3, dtype=np.int64)
    vis3 = np.empty(3, dtype=np.int64)
    len3 = np.empty(3)
    for t in range(t_n):
        g = (t * groups) // t_n
        p1 = idx[t, 0]
        p2 = idx[t, 1]
        p3 = idx[t, 2]
        ax, ay, az = (
            local[p2, 0] - local[p1, 0],
            local[p2, 1] - local[p1, 1],
            local[p2, 2] - local[p1, 2],
        )
        bx, by, bz = (
            local[p3, 0] - local[p1, 0],
            local[p3, 1] - local[p1, 1],
            local[p3, 2] - local[p1, 2],
        )
        cx, cy, cz = (
            local[p2, 0] - local[p3, 0],
            local[p2, 1] - local[p3, 1],
            local[p2, 2] - local[p3, 2],
        )
        na = np.sqrt(ax * ax + ay * ay + az * az)  # line 1->2
        nb = np.sqrt(bx * bx + by * by + bz * bz)  # line 1->3
        nc = np.sqrt(cx * cx + cy * cy + cz * cz)  # line 2->3
        th1 = _rbin(np.arccos(min(abs(ax * bx + ay * by + az * bz) / (na * nb), 1.0)) / _PI_2)
        th2 = _rbin(np.arccos(min(abs(cx * bx + cy * by + cz * bz) / (nc * nb), 1.0)) / _PI_2)
        th3 = _rbin(np.arccos(min(abs(cx * ax + cy * ay + cz * az) / (nc * na), 1.0)) / _PI_2)
        len3[0], len3[1], len3[2] = na, nb, nc
        in_sum = 0
        cnt_sum = 0
        for k in range(3):
            a = p1 if k < 2 else p2
            b = p2 if k == 0 else p3
            ins, vis = _line(flat, cells, a, b)
            ins3[k], vis3[k] = ins, vis
            in_sum += ins
            cnt_sum += vis
            b2 = _rbin(len3[k] / maxd2)
            if ins >= vis - 1:
                hist[g, 6, b2] += 1.0
            elif ins <= 7:
                hist[g, 7, b2] += 1.0
            else:
                hist[g, 8, b2] += 1.0
                hist[g, 9, _rbin(ins / vis)] += 1.0
        if in_sum <= 21:
            cls = 1
        elif cnt_sum - in_sum < 4:
            cls = 0
        else:
            cls = 2
        # each angle is weighted by the voxel count of the line opposite its vertex
        hist[g, cls, th1] += vis3[2] / 32.0  # angle at p1, opposite line 2->3
        hist[g, cls, th2] += vis3[0] / 32.0  # angle at p3, opposite line 1->2
        hist[g, cls, th3] += vis3[1] / 32.0  # angle at p2, opposite line 1->3
        hist[g, 3 + cls, _rbin(np.sqrt(np.sqrt(heron[t])) / maxd3)] += 1.0
    return hist


@njit(cache=True, nogil=True)
def heron_products(local: np.ndarray, idx: np.ndarray) -> np.ndarray:  # pragma: no cover
    """s(s-a)(s-b)(s-c) of each triple's triangle (area²); -1 for triples with repeated indices."""
    out = np.empty(idx.shape[0])
    for t in range(idx.shape[0]):
        i, j, k = idx[t, 0], idx[t, 1], idx[t, 2]
        if i == j or i == k or j == k:  # noqa: SIM109 (plain compares for numba)
            out[t] = -1.0
            continue
        a = np.sqrt(
            (local[j, 0] - local[i, 0]) ** 2
            + (local[j, 1] - local[i, 1]) ** 2
            + (local[j, 2] - local[i, 2]) ** 2
        )
        b = np.sqrt(
            (local[k, 0] - local[i, 0]) ** 2
            + (local[k, 1] - local[i, 1]) ** 2
            + (local[k, 2] - local[i, 2]) ** 2
        )
        c = np.sqrt(
            (local[j, 0] - local[k, 0]) ** 2
            + (local[j, 1] - local[k, 1]) ** 2
            + (local[j, 2] - local[k, 2]) ** 2
        )
        s = 0.5 * (a + b + c)
        out[t] = s * (s - a) * (s - b) * (s - c)
    return out


@njit(cache=True, nogil=True)
def centre_and_scale(pts: np.ndarray, half: float) -> tuple[np.ndarray, float]:  # pragma: no cover
    """Centre (N, 3) float64 points on their centroid and scale the farthest to radius `half`.

    Returns (scaled points, original radius); radius is NaN if any coordinate is not finite.
    """
    n = pts.shape[0]
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    for i in range(n):
        c0 += pts[i, 0]
        c1 += pts[i, 1]
        c2 += pts[i, 2]
    c0 /= n
    c1 /= n
    c2 /= n
    local = np.empty((n, 3))
    r2 = 0.0
    for i in range(n):
        x = pts[i, 0] - c0
        y = pts[i, 1] - c1
        z = pts[i, 2] - c2
        local[i, 0] = x
        local[i, 1] = y
        local[i, 2] = z
        r2 = max(r2, x * x + y * y + z * z)
    radius = np.sqrt(r2)
    if not np.isfinite(c0 + c1 + c2) or not np.isfinite(radius):
        return local, np.nan
    if radius > 0.0:
        s = half / radius
        for i in range(n):
            local[i, 0] *= s
            local[i, 1] *= s
            local[i, 2] *= s
    return local, radius


@njit(cache=True, nogil=True, fastmath=True)
def l1_rows(table: np.ndarray, q: np.ndarray) -> np.ndarray:  # pragma: no cover - JIT
    """L1 distance of q (F,) to every row of table (V, F), float32, without a (V, F) temporary
    (numpy's abs(table - q).sum(axis=1) allocates and walks one; the view matcher and the
    open-set reference scan are this loop)."""
    n, f = table.shape
    out = np.empty(n, dtype=np.float32)
    for i in range(n):
        s = np.float32(0.0)
        for j in range(f):
            s += abs(table[i, j] - q[j])
        out[i] = s
    return out
