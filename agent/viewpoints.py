"""The viewpoint planner: where to stand to look at one object (pure).

One module for the mission's open-loop views and for tours planned over them (issue 18):

- `view_range(size_m, height_m, ...)`: each object's range (horizontal camera-object distance)
  from its size in the survey so that it spans `target_px` pixels, never nearer than
  `min_range` (the pass-through limit, the field of view, the base's clearance) or
  `min_radius_m` (default 1.0 m, the edge's nearest training views) and never farther than
  `radius_m`; `range_mode = "fixed"` keeps the paper's 1.3 m for every object.
- `candidate_viewpoints(...)`: a ring of candidate viewpoints round an object at its range, each
  with the obstacle (another object seen) that blocks it, if any — what a tour planner chooses
  from. `blocked_by(...)` is the reachability check.
- `plan_viewpoints(...)`: the universal viewpoint set (four orthogonal views by default). For an
  object at o and the robot at p, θ0 is the bearing from the object to the robot, so the first
  viewpoint is the nearest; viewpoint i stands on the circle of horizontal radius r at bearing
  θ0 + a_i and faces the object. A viewpoint blocked by an obstacle moves round the circle to the
  nearest free bearing within ±45° (and says so; "free" may also be asked of the robot's
  grid); the base stands `forward_m` further out than the camera so that the *camera* is r
  from the object.
- `arc_waypoints`, `detour`: how to drive there (round the circle; around objects on the way).
No occlusion reasoning and no next-best-view: the robot drives, captures, and sends.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from agent.config import ViewpointConfig
from firmware_bridge.camera.base import Intrinsics, Mount

#: an obstacle seen: (x, y, radius) in the odometry frame, metres
Obstacle = tuple[float, float, float]


@dataclass(frozen=True)
class Viewpoint:
    """One planned view. index: position in the request (0..count-1); angle_rad: bearing of the
    viewpoint around the object, relative to θ0 (the view_t.view_angle); x, y (m), theta (rad):
    the base pose to drive to, heading at the object; range_m: horizontal camera-object
    distance; blocked: no free bearing was found near the nominal one (an obstacle is there)."""

    index: int
    angle_rad: float
    x: float
    y: float
    theta: float
    range_m: float = 1.3
    blocked: bool = False


@dataclass(frozen=True)
class ViewCandidate:
    """A candidate viewpoint round an object: bearing (rad, odometry frame, seen from the
    object), range_m, the base pose (x, y, theta facing the object) and the index of the
    obstacle that makes it unreachable (-1: reachable)."""

    bearing_rad: float
    range_m: float
    x: float
    y: float
    theta: float
    blocked_by: int = -1

    @property
    def reachable(self) -> bool:
        return self.blocked_by < 0


def min_range(
    size_m: float,
    config: ViewpointConfig,
    mount: Mount,
    near_m: float,
    intrinsics: Intrinsics | None = None,
    margin_deg: float = 3.0,
) -> float:
    """The nearest usable range for an object `size_m` across: its near side at least 5 cm
    beyond the pass-through's `near_m` (depth along the optical axis) and inside the image's
    lower border by `margin_deg`, and the base (at `mount.forward_m` behind the camera) at
    least `base_radius_m + clearance_m` from the object's side."""
    intr = intrinsics or Intrinsics.kinect()
    half = size_m / 2.0
    h, tilt = mount.height_m, mount.tilt_rad
    # depth of the object's near foot point at horizontal distance d: d cos(tilt) + h sin(tilt)
    r_depth = (near_m + 0.05 - h * math.sin(tilt)) / max(math.cos(tilt), 1e-6) + half
    lowest = tilt + math.atan((intr.height - 1 - intr.cy) / intr.fy) - math.radians(margin_deg)
    r_fov = h / math.tan(lowest) + half if lowest < math.pi / 2 else half
    r_base = config.base_radius_m + config.clearance_m + half - mount.forward_m
    return max(r_depth, r_fov, r_base, 0.2)


def view_range(
    size_m: float,
    height_m: float,
    config: ViewpointConfig,
    mount: Mount,
    near_m: float,
    intrinsics: Intrinsics | None = None,
) -> float:
    """The object's viewpoint range (see the module doc): `radius_m` when fixed or when the
    object already spans `target_px` there; else the range at which it does, but not nearer
    than `min_range` nor `min_radius_m`. size_m: largest extent seen in the survey; height_m:
    its height."""
    if config.range_mode == "fixed" or size_m <= 0.0:
        return config.radius_m
    intr = intrinsics or Intrinsics.kinect()
    dz = mount.height_m - height_m / 2.0
    dist = intr.fx * size_m / config.target_px  # camera-object distance giving target_px
    r = math.sqrt(max(dist * dist - dz * dz, 0.0))
    lo = max(min_range(size_m, config, mount, near_m, intr), config.min_radius_m)
    lo = min(lo, config.radius_m)
    return max(lo, min(r, config.radius_m))


def blocked_by(x: float, y: float, obstacles: Sequence[Obstacle], config: ViewpointConfig) -> int:
    """Index of the first obstacle the base at (x, y) would touch (its radius + the base's +
    the clearance), -1 if none."""
    need = config.base_radius_m + config.clearance_m
    for i, (ox, oy, rad) in enumerate(obstacles):
        if math.hypot(x - ox, y - oy) < rad + need:
            return i
    return -1


def _pose_at(
    obj_xy: tuple[float, float], bearing: float, radius: float
) -> tuple[float, float, float]:
    return (
        obj_xy[0] + radius * math.cos(bearing),
        obj_xy[1] + radius * math.sin(bearing),
        wrap_angle(bearing + math.pi),
    )


def candidate_viewpoints(
    obj_xy: tuple[float, float],
    range_m: float,
    obstacles: Sequence[Obstacle] = (),
    config: ViewpointConfig | None = None,
    forward_m: float = 0.0,
    n: int = 24,
) -> tuple[ViewCandidate, ...]:
    """`n` candidate viewpoints evenly round the object at `range_m` (bearing 0 first), each
    checked against the obstacles seen."""
    cfg = config or ViewpointConfig()
    out = []
    for k in range(n):
        b = wrap_angle(2.0 * math.pi * k / n)
        x, y, th = _pose_at(obj_xy, b, range_m + forward_m)
        out.append(ViewCandidate(b, range_m, x, y, th, blocked_by(x, y, obstacles, cfg)))
    return tuple(out)


def wrap_angle(a: float) -> float:
    """Angle wrapped to (-π, π]."""
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if w == -math.pi else w


def plan_viewpoints(
    obj_xy: tuple[float, float],
    robot_xy: tuple[float, float],
    config: ViewpointConfig,
    forward_m: float = 0.0,
    radius_m: float | None = None,
    obstacles: Sequence[Obstacle] = (),
    shift_step_deg: float = 15.0,
    max_shift_deg: float = 45.0,
    free: Callable[[float, float], bool] | None = None,
) -> tuple[Viewpoint, ...]:
    """Viewpoints around `obj_xy` at `radius_m` (default `config.radius_m`), visited in
    increasing angle around the object (so the path goes round the circle instead of crossing
    it), the first one nearest the robot. A viewpoint whose base pose an obstacle blocks moves to
    the nearest free bearing within ±max_shift_deg (angle_rad is the bearing actually used); if
    none is free it stays and is marked `blocked`. `free(x, y)`, when given, is a second test a
    base pose must pass (the robot's own occupancy grid: walls, tables and anything else seen)."""
    ox, oy = obj_xy
    dx, dy = robot_xy[0] - ox, robot_xy[1] - oy
    theta0 = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-6 else 0.0
    r_cam = config.radius_m if radius_m is None else radius_m
    radius = r_cam + forward_m
    offsets = sorted({round(a % 360.0, 6) for a in config.angles_deg})
    steps = int(max_shift_deg // shift_step_deg) if obstacles or free is not None else 0
    shifts = [0.0] + [s * k * shift_step_deg for k in range(1, steps + 1) for s in (1, -1)]
    out = []
    for i, a_deg in enumerate(offsets):
        for sh in shifts:
            a = math.radians(a_deg + sh)
            x, y, th = _pose_at(obj_xy, theta0 + a, radius)
            if blocked_by(x, y, obstacles, config) < 0 and (free is None or free(x, y)):
                out.append(Viewpoint(i, wrap_angle(a), x, y, th, r_cam))
                break
        else:
            a = math.radians(a_deg)
            x, y, th = _pose_at(obj_xy, theta0 + a, radius)
            out.append(Viewpoint(i, wrap_angle(a), x, y, th, r_cam, blocked=True))
    return tuple(out)


def arc_waypoints(
    obj_xy: tuple[float, float],
    start_xy: tuple[float, float],
    goal: Viewpoint,
    max_step_deg: float = 60.0,
) -> tuple[tuple[float, float, float], ...]:
    """Base poses (x, y, theta facing the object) along the circle through the goal from the
    start's bearing to the goal's, at most `max_step_deg` apart, ending at the goal. A straight
    chord between viewpoints far apart on the circle would pass close to the object."""
    ox, oy = obj_xy
    radius = math.hypot(goal.x - ox, goal.y - oy)
    b0 = math.atan2(start_xy[1] - oy, start_xy[0] - ox)
    b1 = math.atan2(goal.y - oy, goal.x - ox)
    delta = wrap_angle(b1 - b0)
    n = max(1, math.ceil(abs(math.degrees(delta)) / max_step_deg))
    pts = []
    for k in range(1, n):
        b = b0 + delta * k / n
        pts.append((ox + radius * math.cos(b), oy + radius * math.sin(b), wrap_angle(b + math.pi)))
    pts.append((goal.x, goal.y, goal.theta))
    return tuple(pts)


def detour(
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
    obstacles: Sequence[tuple[float, float]],
    clearance_m: float = 0.5,
) -> tuple[tuple[float, float], ...]:
    """Waypoints (x, y) to insert on the straight drive from start to goal so that it passes no
    known object closer than `clearance_m` (base radius + object radius + margin, metres).

    Open loop and cheap, as the paper's robot: for the obstacle nearest the start that the segment
    passes too close to, one waypoint beside it (on the side the segment already passes),
    `clearance_m` + 0.1 m from its centre; then the two halves are checked again (at most a few
    detours). Obstacles within `clearance_m` of the start or goal are ignored (the goal is on a
    viewpoint circle around an object; the start may be one)."""

    def too_close(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float] | None:
        ax, ay = a
        dx, dy = b[0] - ax, b[1] - ay
        n2 = dx * dx + dy * dy
        best, best_t = None, 2.0
        for ox, oy in obstacles:
            if math.dist((ox, oy), a) < clearance_m or math.dist((ox, oy), b) < clearance_m:
                continue
            t = 0.0 if n2 < 1e-12 else max(0.0, min(1.0, ((ox - ax) * dx + (oy - ay) * dy) / n2))
            if math.dist((ox, oy), (ax + t * dx, ay + t * dy)) < clearance_m and t < best_t:
                best, best_t = (ox, oy), t
        return best

    def plan(
        a: tuple[float, float], b: tuple[float, float], depth: int
    ) -> list[tuple[float, float]]:
        ob = too_close(a, b)
        if ob is None or depth == 0:
            return []
        dx, dy = b[0] - a[0], b[1] - a[1]
        n = math.hypot(dx, dy) or 1.0
        px, py = -dy / n, dx / n  # left normal of the segment
        side = 1.0 if (ob[0] - a[0]) * px + (ob[1] - a[1]) * py < 0 else -1.0
        r = clearance_m + 0.1
        w = (ob[0] + side * px * r, ob[1] + side * py * r)
        return [*plan(a, w, depth - 1), w, *plan(w, b, depth - 1)]

    return tuple(plan(start_xy, goal_xy, 3))
