"""Occupancy grid: free along beams, occupied at returns, unknown behind, growth, bad scans."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge_server.errors import ScanError
from edge_server.map.localisation import Pose2D
from edge_server.map.occupancy import OccupancyGrid, Scan


def ring_scan(pose: Pose2D, r: float, n: int = 720, range_max: float = 4.0) -> Scan:
    return Scan(pose, 0.0, 0.0, -math.pi, 2 * math.pi / n, 0.1, range_max, (r,) * n)


def prob_at(grid: OccupancyGrid, x: float, y: float) -> float:
    ((row, col),) = grid.cells(np.array([[x, y]]))
    return float(grid.probabilities()[row, col])


def test_ring_of_returns_marks_free_inside_occupied_at_wall_unknown_behind() -> None:
    g = OccupancyGrid(0.05)
    for _ in range(3):
        g.integrate(ring_scan(Pose2D(0, 0, 0), 2.0))
    for a in np.linspace(0, 2 * math.pi, 16, endpoint=False):
        c, s = math.cos(a), math.sin(a)
        assert prob_at(g, 1.0 * c, 1.0 * s) < 0.3  # free (3 misses)
        assert prob_at(g, 2.0 * c, 2.0 * s) > 0.8  # wall
        assert prob_at(g, 3.0 * c, 3.0 * s) == 0.5  # never seen


def test_max_range_beams_clear_but_do_not_hit() -> None:
    g = OccupancyGrid(0.05)
    g.integrate(ring_scan(Pose2D(0, 0, 0), 10.0, range_max=3.0))
    assert g.probabilities().max() == 0.5  # nothing occupied
    assert prob_at(g, 2.5, 0.0) < 0.5


def test_no_return_beams_change_nothing() -> None:
    g = OccupancyGrid(0.05)
    n = 90
    used = g.integrate(
        Scan(Pose2D(0, 0, 0), 0, 0, 0.0, 0.01, 0.1, 4.0, (0.0,) * (n - 1) + (math.nan,))
    )
    assert used == 0 and g.logodds.size == 0


def test_pose_and_sensor_offset_are_applied() -> None:
    g = OccupancyGrid(0.05)
    # robot at (1, 1) facing +y, sensor 0.2 m ahead, one beam straight ahead hitting at 1.5 m
    g.integrate(Scan(Pose2D(1.0, 1.0, math.pi / 2), 0.2, 0.0, 0.0, 0.0, 0.1, 4.0, (1.5,)))
    assert prob_at(g, 1.0, 1.0 + 0.2 + 1.5 + 0.01) > 0.5
    assert prob_at(g, 1.0, 1.9) < 0.5


def test_growth_keeps_earlier_content_in_place() -> None:
    g = OccupancyGrid(0.05, margin_m=0.5)
    g.integrate(ring_scan(Pose2D(0, 0, 0), 1.0))
    before = prob_at(g, 1.0, 0.0)
    shape = g.shape
    g.integrate(ring_scan(Pose2D(6.0, -4.0, 0.3), 1.0))
    assert g.shape[0] > shape[0] and g.shape[1] > shape[1]
    assert prob_at(g, 1.0, 0.0) == before > 0.5
    assert prob_at(g, 6.98, -4.0) > 0.5


def test_wild_pose_is_refused_and_grid_unchanged() -> None:
    g = OccupancyGrid(0.05, max_side=400)
    g.integrate(ring_scan(Pose2D(0, 0, 0), 1.0))
    snap, origin = g.logodds.copy(), g.origin
    with pytest.raises(ScanError):
        g.integrate(ring_scan(Pose2D(1e6, 0, 0), 1.0))
    assert g.origin == origin and np.array_equal(g.logodds, snap)


@pytest.mark.parametrize(
    "kw",
    [
        dict(range_min=2.0, range_max=1.0),
        dict(angle_increment=0.0),
        dict(ranges=()),
        dict(angle_min=math.nan),
        dict(range_max=1e9),
    ],
)
def test_bad_scans_are_refused(kw: dict[str, object]) -> None:
    args: dict[str, object] = dict(pose=Pose2D(0, 0, 0), sensor_x=0.0, sensor_y=0.0,
                                   angle_min=0.0, angle_increment=0.01, range_min=0.1,
                                   range_max=4.0, ranges=(1.0, 1.0))  # fmt: skip
    args.update(kw)
    with pytest.raises(ScanError):
        Scan(**args)  # type: ignore[arg-type]


def test_scan_from_lcm_and_its_checks() -> None:
    from lcmtypes.robocloud import scan_t

    msg = scan_t()
    msg.header.robot_id = "r1"
    msg.pose.x, msg.pose.y, msg.pose.theta = 0.5, 0.0, 0.0
    msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max = -0.5, 0.01, 0.3, 4.0
    msg.ranges = [2.0] * 101
    msg.n_ranges = 101
    msg.heights = msg.extents = [0.0] * 101
    scan = Scan.from_lcm(scan_t.decode(msg.encode()))
    assert scan.pose == Pose2D(0.5, 0.0, 0.0) and len(scan.ranges) == 101
    msg.n_ranges = 100
    with pytest.raises(ScanError):
        Scan.from_lcm(msg)
    msg.n_ranges, msg.pose.theta = 101, math.inf
    with pytest.raises(ScanError):
        Scan.from_lcm(msg)


def test_image_is_north_up() -> None:
    g = OccupancyGrid(0.1, margin_m=0.0)
    g.integrate(Scan(Pose2D(0, 0, 0), 0, 0, math.pi / 2, 0.0, 0.1, 4.0, (2.0,)))  # hit at +y
    img = g.to_image()
    rows, _ = np.nonzero(img < 100)
    assert rows.max() < img.shape[0] / 2  # occupied cell in the top half


any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=60, deadline=None)
@given(
    x=any_float, y=any_float, theta=any_float, sx=any_float, a0=any_float, inc=any_float,
    rmin=any_float, rmax=any_float, ranges=st.lists(any_float, min_size=0, max_size=50),
)  # fmt: skip
def test_hostile_scan_messages_are_refused_or_integrated_never_crash(
    x: float, y: float, theta: float, sx: float, a0: float, inc: float,
    rmin: float, rmax: float, ranges: list[float],
) -> None:  # fmt: skip
    from lcmtypes.robocloud import scan_t

    msg = scan_t()
    msg.pose.x, msg.pose.y, msg.pose.theta = x, y, theta
    msg.sensor_x, msg.angle_min, msg.angle_increment = sx, a0, inc
    msg.range_min, msg.range_max = rmin, rmax
    msg.ranges, msg.n_ranges = ranges, len(ranges)
    msg.heights = msg.extents = [0.0] * len(ranges)
    g = OccupancyGrid(0.1, max_side=500)
    try:
        g.integrate(Scan.from_lcm(scan_t.decode(msg.encode())))
    except ScanError:
        return
    assert max(g.shape) <= 500
    assert np.isfinite(g.logodds).all() and np.abs(g.logodds).max(initial=0) <= 4.0


def test_oversized_scan_is_refused_before_any_work() -> None:
    g = OccupancyGrid(0.05)
    huge = Scan(Pose2D(0, 0, 0), 0, 0, -math.pi, 2 * math.pi / 8192, 0.1, 95.0, (95.0,) * 8192)
    with pytest.raises(ScanError, match="ray points"):
        g.integrate(huge)
    assert g.logodds.size == 0
    with pytest.raises(ScanError):
        Scan(Pose2D(0, 0, 0), 50.0, 0, 0.0, 0.1, 0.1, 4.0, (1.0,))  # sensor 50 m off the base


def test_negative_ranges_clear_the_floor_without_a_hit() -> None:
    g = OccupancyGrid(0.05)
    for _ in range(2):
        g.integrate(ring_scan(Pose2D(0, 0, 0), -2.0))
    assert g.probabilities().max() == 0.5  # nothing occupied
    assert prob_at(g, 1.9, 0.0) < 0.35 and prob_at(g, 0.0, -1.5) < 0.35
    assert prob_at(g, 2.3, 0.0) == 0.5  # beyond the floor seen: unknown


def test_a_return_occupies_the_obstacle_depth_behind_it() -> None:
    thick, thin = OccupancyGrid(0.05, thickness_m=0.3), OccupancyGrid(0.05, thickness_m=0.0)
    for g in (thick, thin):
        g.integrate(Scan(Pose2D(0, 0, 0), 0, 0, 0.0, 0.0, 0.1, 4.0, (1.0,)))
    assert prob_at(thick, 1.02, 0.0) > 0.65 and prob_at(thick, 1.27, 0.0) > 0.65
    assert prob_at(thick, 1.37, 0.0) == 0.5
    assert prob_at(thin, 1.02, 0.0) > 0.65 and prob_at(thin, 1.12, 0.0) == 0.5
    with pytest.raises(ScanError):
        OccupancyGrid(0.05, thickness_m=-0.1)


def _column_scan(x: float, r: float, **kw: Any) -> Scan:
    """One beam along +x from (x, 0), a 1.1 m camera whose view's upper edge falls 0.25 m per
    metre (the column at distance d seen up to 1.1 - 0.25 d)."""
    return Scan(Pose2D(x, 0.0, 0.0), 0.0, 0.0, 0.0, 0.01, 0.0, 4.0, (r,), 1.1, 0.25, **kw)


def test_column_model_keeps_a_table_top_the_floor_under_it_cannot_clear() -> None:
    """A table top (lowest point 0.7 m) seen from close by, 0.5 m deep: occupied over its depth;
    floor seen under it from afar (the column there seen only up to < 0.7 m) leaves it
    occupied; a look that saw up to its height clears it; a planar scan clears it as before."""
    g = OccupancyGrid(0.05, thickness_m=0.0)
    g.integrate(_column_scan(1.0, 0.6, heights=(0.7,), extents=(0.5,)))  # top at x 1.6 .. 2.1
    top = np.array([[x, 0.0] for x in (1.62, 1.85, 2.08)])
    rc = g.cells(top)
    occupied = g.logodds[rc[:, 0], rc[:, 1]]
    assert (occupied > 0).all(), occupied  # the whole seen depth, not one cell
    assert g.obstacle_z[rc[:, 0], rc[:, 1]] == pytest.approx(0.7)
    for _ in range(10):  # from x = -0.5: at 2.1 m the view reaches 1.1 - 0.25 * 2.35 < 0.7 m
        g.integrate(_column_scan(-0.5, -3.0))
    assert (g.logodds[rc[:, 0], rc[:, 1]] == occupied).all()
    before = g.cells(np.array([[1.0, 0.0]]))[0]
    assert g.logodds[before[0], before[1]] < 0  # the floor in front is still cleared
    near = g.copy()
    for _ in range(10):  # from x = 1.0: at <= 1.1 m away the view reaches >= 0.825 m
        near.integrate(_column_scan(1.0, -2.5))
    assert (near.logodds[rc[:, 0], rc[:, 1]] < 0).all()
    assert (near.obstacle_z[rc[:, 0], rc[:, 1]] == 0).all()  # free again: no height kept
    planar = OccupancyGrid(0.05, thickness_m=0.0)  # no sensor height: the 2D grid as before
    planar.integrate(_column_scan(1.0, 0.6, heights=(0.7,), extents=(0.5,)))
    for _ in range(10):
        planar.integrate(Scan(Pose2D(-0.5, 0.0, 0.0), 0.0, 0.0, 0.0, 0.01, 0.0, 4.0, (-3.0,)))
    assert (planar.logodds[rc[:, 0], rc[:, 1]] < 0).all()


def test_column_fields_are_checked() -> None:
    ok = dict(heights=(0.5,), extents=(0.2,))
    assert _column_scan(0.0, 1.0, **ok).heights == (0.5,)
    for bad in (
        dict(heights=(0.5, 0.5)),
        dict(heights=(math.nan,)),
        dict(heights=(-1.0,)),
        dict(extents=(3.0,)),
        dict(extents=(0.1, 0.1)),
    ):
        with pytest.raises(ScanError):
            _column_scan(0.0, 1.0, **bad)
    with pytest.raises(ScanError):
        Scan(Pose2D(0, 0, 0), 0, 0, 0, 0.01, 0, 4, (1.0,), math.inf, 0.0)
    with pytest.raises(ScanError):
        Scan(Pose2D(0, 0, 0), 0, 0, 0, 0.01, 0, 4, (1.0,), 1.0, 1e9)
