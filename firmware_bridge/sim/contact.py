"""Contact between the emulated base and the world: which bumper side touches what.

Obstacles are the world's walls (the room boundary), table and wall-block footprints
(rectangles) and object footprints (circles from their extents). The Create 2's bumper covers
the front half of the base; a contact within ±25° of the heading presses both sides.
Pure functions over the world geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.sim.world import World

ROBOT_RADIUS_M = 0.17  # Create 2: 0.34 m diameter


@dataclass(frozen=True)
class Obstacles:
    half_x: float
    half_y: float
    circles: tuple[tuple[float, float, float], ...]  # x, y, radius (m)
    rects: tuple[tuple[float, float, float, float, float], ...]  # x, y, yaw, half_l, half_d


def obstacles(world: World) -> Obstacles:
    circles = []
    for t in world.truth():
        ex, ey = t["extents_m"][0], t["extents_m"][1]
        circles.append((t["footprint_m"][0], t["footprint_m"][1], math.hypot(ex, ey) / 2))
    rects = tuple((t.x, t.y, t.yaw_rad, t.length / 2, t.depth / 2) for t in world.tables) + tuple(
        (b.x, b.y, b.yaw_rad, b.length / 2, b.thickness / 2) for b in world.walls
    )
    return Obstacles(world.size_x / 2, world.size_y / 2, tuple(circles), rects)


def _contact_points(obs: Obstacles, x: float, y: float, r: float) -> list[tuple[float, float]]:
    """Nearest points of every obstacle the disc (x, y, r) touches."""
    pts = []
    if x + r >= obs.half_x:
        pts.append((obs.half_x, y))
    if x - r <= -obs.half_x:
        pts.append((-obs.half_x, y))
    if y + r >= obs.half_y:
        pts.append((x, obs.half_y))
    if y - r <= -obs.half_y:
        pts.append((x, -obs.half_y))
    for cx, cy, cr in obs.circles:
        d = math.hypot(x - cx, y - cy)
        if d <= r + cr:
            k = cr / d if d > 1e-9 else 0.0
            pts.append((cx + (x - cx) * k, cy + (y - cy) * k))
    for tx, ty, yaw, hl, hd in obs.rects:
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = c * (x - tx) + s * (y - ty), -s * (x - tx) + c * (y - ty)
        qx, qy = min(max(lx, -hl), hl), min(max(ly, -hd), hd)
        if math.hypot(lx - qx, ly - qy) <= r:
            pts.append((tx + c * qx - s * qy, ty + s * qx + c * qy))
    return pts


def bumper(
    obs: Obstacles, pose: tuple[float, float, float], radius: float = ROBOT_RADIUS_M
) -> str | None:
    """The bumper sides pressed ("left", "right", "both" or None) at base pose (x m, y m,
    heading rad). Contacts behind the base (outside the front half) press nothing."""
    x, y, th = pose
    left = right = False
    for px, py in _contact_points(obs, x, y, radius):
        a = math.atan2(py - y, px - x) - th
        a = math.atan2(math.sin(a), math.cos(a))
        if abs(a) > math.pi / 2:
            continue
        if abs(a) <= math.radians(25.0):
            left = right = True
        elif a > 0:
            left = True
        else:
            right = True
    if left and right:
        return "both"
    return "left" if left else "right" if right else None
