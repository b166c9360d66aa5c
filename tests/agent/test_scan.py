"""Depth-derived scans: obstacles at the right bearing and range; floor-only bins report free
floor (negative ranges); invalid frames give no returns."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.config import ScanConfig
from agent.scan import depth_scan
from firmware_bridge.camera.base import Mount
from tests.agent.synth import Box, render


def test_box_ahead_gives_ranges_at_its_face() -> None:
    box = Box((1.5, -0.2, 0.0), (1.7, 0.2, 0.4), 1)
    frame, _ = render([box], mount=Mount(1.1, math.radians(30)))
    scan = depth_scan(frame)
    hit = scan.ranges > 0
    assert hit.any()
    bearings = scan.angle_min + scan.angle_increment * np.flatnonzero(hit)
    assert np.all(np.abs(bearings) < math.atan2(0.2, 1.5) + 2 * scan.angle_increment)
    # nearest range per bin is the front face at x = 1.5 (range = 1.5 / cos(bearing))
    np.testing.assert_allclose(scan.ranges[hit] * np.cos(bearings), 1.5, atol=0.02)


def test_floor_only_frames_report_free_floor_and_invalid_frames_no_returns() -> None:
    frame, _ = render([], mount=Mount(1.1, math.radians(30)))
    r = depth_scan(frame).ranges
    # every bin saw floor and no obstacle: minus the farthest floor range (range_max = 4 m)
    assert (r < 0).all() and np.all(r > -4.0 - 1e-6) and np.all(r < -3.5)
    assert not depth_scan(frame, ScanConfig(floor_free=False)).ranges.any()
    bad = dataclasses.replace(frame, depth=np.full_like(frame.depth, np.nan))
    assert not depth_scan(bad).ranges.any()


def test_a_table_top_seen_from_above_reports_its_height_depth_and_the_view_limit() -> None:
    """The column model's inputs: a 3 cm top at 0.7 m, 1.0-1.5 m ahead (no legs), seen from a
    1.1 m camera tilted 40° down; the wall 3 m ahead has no depth and its foot on the floor."""
    top = Box((1.0, -0.3, 0.67), (1.5, 0.3, 0.7), 0)
    wall = Box((3.0, -3.0, 0.0), (3.2, 3.0, 2.0), 0)
    mount = Mount(1.1, math.radians(40))
    frame, _ = render([top, wall], mount=mount)
    scan = depth_scan(frame)
    assert scan.heights is not None and scan.extents is not None
    intr = frame.intrinsics
    assert scan.sensor_z == pytest.approx(1.1)
    # the view's upper edge: tilt minus the half field of view above the optical axis
    assert scan.top_slope == pytest.approx(
        math.tan(math.radians(40) - math.atan((intr.cy + 0.5) / intr.fy)), abs=0.01
    )
    bearing = scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
    on_top = (scan.ranges > 0) & (np.abs(np.tan(bearing)) < 0.25 / 1.0)
    assert on_top.sum() > 10
    np.testing.assert_allclose(scan.ranges[on_top] * np.cos(bearing[on_top]), 1.0, atol=0.03)
    assert np.all(scan.heights[on_top] > 0.6), scan.heights[on_top]
    # straight ahead the top is in view up to where its 0.4 m below the camera meets the view's
    # upper edge (off the axis the bin leaves the top by its side first)
    ahead = on_top & (np.abs(np.tan(bearing)) < 0.05)
    seen_depth = min(1.5, 0.4 / scan.top_slope) - 1.0
    assert ahead.any() and np.all(np.abs(scan.extents[ahead] - seen_depth) < 0.05)
    assert np.all(scan.extents[on_top] > 0.15), scan.extents[on_top]
    at_wall = (scan.ranges > 2.9) & (np.abs(bearing) > math.atan2(0.4, 1.0))
    assert at_wall.any() and np.all(scan.extents[at_wall] < 0.05)
    assert np.all(scan.heights[at_wall] < 0.1)
