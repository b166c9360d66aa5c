"""Typed configuration of the agent: TOML → frozen dataclasses, validated at start.

Every section is a frozen dataclass with defaults; `load_config(path)` reads a TOML file, rejects
unknown keys and wrong types, checks ranges, and raises `ConfigError` whose message names the field
(``perception.near_m: must be < far_m``). Units are in the field names (_m metres, _s seconds,
_deg degrees, _ms milliseconds, _px pixels).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.errors import ConfigError


def _check(cond: bool, name: str, why: str) -> None:
    if not cond:
        raise ConfigError(f"{name}: {why}")


@dataclass(frozen=True)
class PerceptionConfig:
    """Segmentation of one organized RGB-D frame (see `agent.perception.segment`).

    near_m / far_m: pass-through on depth along the optical axis (the paper: 1.0–3.5 m).
    plane_threshold_m: RANSAC inlier distance to a plane.
    ransac_sample: points drawn from the valid pixels for hypothesis scoring.
    ransac_iterations: plane hypotheses scored per plane, all at once (vectorised).
    max_planes: horizontal planes removed (floor, then table tops).
    min_plane_points: a plane needs this many inliers in the full frame.
    horizontal_tolerance_deg: a plane counts as horizontal (floor/table) if its normal is within
        this angle of the base frame's up axis (uses Frame.mount).
    floor_height_max_m: a horizontal plane lower than this (base frame, metres) is the floor.
    min_table_size_m: a table top's connected region must span at least this (base x or y);
        smaller horizontal patches (box tops) stay with their objects.
    min_table_height_m: a horizontal plane above the floor but lower than this is part of an
        object (a tray's bottom, a lying book), not a table top.
    max_table_solid: a table-sized top is furniture (a table, a seat) only if under less than
        this share of its near edge a face goes down (`planes.solid_below`): a big box's top
        stays with the box (docs/agent.md, "Objects and furniture").
    depth_jump_m / depth_jump_rel: neighbouring pixels whose depth differs by more than
        max(depth_jump_m, depth_jump_rel * depth) are not connected.
    min_points: smallest object cluster, pixels.
    max_extent_m: a cluster larger than this in any base-frame dimension is not an object
        (walls, furniture); rejected and reported.
    min_height_m: object clusters must rise at least this high above their supporting plane.
    support_gap_m: the bottom of an object must be within this of a horizontal plane (floor or
        table top) to count as standing on it; 0 disables the check.
    huge_cluster_fraction: a single cluster holding more than this share of the valid pixels
        makes the frame degenerate ("one huge cluster").
    seed: RANSAC random seed (deterministic per frame).
    """

    near_m: float = 1.0
    far_m: float = 3.5
    plane_threshold_m: float = 0.010
    ransac_sample: int = 3000
    ransac_iterations: int = 128
    max_planes: int = 3
    min_plane_points: int = 3000
    horizontal_tolerance_deg: float = 15.0
    floor_height_max_m: float = 0.12
    min_table_size_m: float = 0.25
    min_table_height_m: float = 0.15
    max_table_solid: float = 0.5
    depth_jump_m: float = 0.03
    depth_jump_rel: float = 0.02
    min_points: int = 25
    max_extent_m: float = 0.6
    min_height_m: float = 0.02
    support_gap_m: float = 0.06
    huge_cluster_fraction: float = 0.6
    seed: int = 0

    def __post_init__(self) -> None:
        p = "perception."
        _check(self.near_m > 0.0, p + "near_m", "must be > 0")
        _check(self.far_m > self.near_m, p + "far_m", "must be > near_m")
        _check(0.0 < self.plane_threshold_m < 0.2, p + "plane_threshold_m", "must be in (0, 0.2)")
        _check(self.ransac_sample >= 16, p + "ransac_sample", "must be >= 16")
        _check(self.ransac_iterations >= 1, p + "ransac_iterations", "must be >= 1")
        _check(0 <= self.max_planes <= 8, p + "max_planes", "must be in 0..8")
        _check(self.min_plane_points >= 3, p + "min_plane_points", "must be >= 3")
        _check(
            0.0 < self.horizontal_tolerance_deg <= 90.0,
            p + "horizontal_tolerance_deg",
            "must be in (0, 90]",
        )
        _check(self.min_table_size_m > 0.0, p + "min_table_size_m", "must be > 0")
        _check(
            self.min_table_height_m >= self.floor_height_max_m,
            p + "min_table_height_m",
            "must be >= floor_height_max_m",
        )
        _check(0.0 < self.max_table_solid <= 1.0, p + "max_table_solid", "must be in (0, 1]")
        _check(self.depth_jump_m > 0.0, p + "depth_jump_m", "must be > 0")
        _check(self.depth_jump_rel >= 0.0, p + "depth_jump_rel", "must be >= 0")
        _check(self.min_points >= 1, p + "min_points", "must be >= 1")
        _check(self.max_extent_m > 0.0, p + "max_extent_m", "must be > 0")
        _check(self.min_height_m >= 0.0, p + "min_height_m", "must be >= 0")
        _check(self.support_gap_m >= 0.0, p + "support_gap_m", "must be >= 0")
        _check(
            0.0 < self.huge_cluster_fraction <= 1.0,
            p + "huge_cluster_fraction",
            "must be in (0, 1]",
        )


@dataclass(frozen=True)
class ViewpointConfig:
    """The universal viewpoint set around one object.

    radius_m: horizontal distance camera-object (the paper: 1.3 m at 1.1 m height → 1.7 m).
    angles_deg: offsets added to θ0 (the bearing from the object to the robot when planning);
        default four orthogonal views; Table III's 3- and 6-view sets are other choices.
    match_radius_m: at a viewpoint, the cluster nearest the expected object position is the
        object if it lies within this horizontal distance; otherwise the view is skipped.
    range_mode: "size" (default): each object's range comes from its size in the survey so
        that it spans at least `target_px` pixels, between the camera's nearest usable range
        (pass-through, field of view, base clearance) and `radius_m`; "fixed": always
        `radius_m` (the paper's 1.3 m).
    target_px: the image extent (pixels) an object's largest side should span.
    min_radius_m: never nearer than this either (default 1.0 m: the nearest range of the edge's
        training views, edge_server/training/views.py; 0 lets the camera's limits decide).
    base_radius_m / clearance_m: the base's footprint radius and the gap kept between it and
        the object (and other objects seen) at a viewpoint.
    """

    radius_m: float = 1.3
    angles_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    match_radius_m: float = 0.5
    range_mode: str = "size"
    target_px: float = 60.0
    min_radius_m: float = 1.0
    base_radius_m: float = 0.17
    clearance_m: float = 0.15

    def __post_init__(self) -> None:
        _check(0.2 <= self.radius_m <= 5.0, "viewpoints.radius_m", "must be in [0.2, 5]")
        _check(
            self.range_mode in ("size", "fixed"),
            "viewpoints.range_mode",
            "must be 'size' or 'fixed'",
        )
        _check(1.0 <= self.target_px <= 480.0, "viewpoints.target_px", "must be in [1, 480]")
        _check(
            0.0 <= self.min_radius_m <= self.radius_m,
            "viewpoints.min_radius_m",
            "must be in [0, radius_m]",
        )
        _check(self.base_radius_m >= 0.0, "viewpoints.base_radius_m", "must be >= 0")
        _check(self.clearance_m >= 0.0, "viewpoints.clearance_m", "must be >= 0")
        _check(self.match_radius_m > 0.0, "viewpoints.match_radius_m", "must be > 0")
        _check(1 <= len(self.angles_deg) <= 16, "viewpoints.angles_deg", "needs 1..16 angles")
        _check(
            all(math.isfinite(a) for a in self.angles_deg),
            "viewpoints.angles_deg",
            "must be finite",
        )


@dataclass(frozen=True)
class SurveyConfig:
    """Object discovery before the visits.

    steps: captures while turning in place through 360° (each step 360/steps degrees; 12 steps
        of 30° are under half the Kinect's 63° field of view, so every object shows up whole).
    poses: optional survey poses [[x, y, theta_deg], ...] in the odometry frame; empty = only
        the in-place turn where the robot stands.
    merge_radius_m: candidates closer than this (horizontal) are the same object.
    min_sightings: a candidate needs this many sightings to be visited.
    """

    steps: int = 12
    poses: tuple[tuple[float, ...], ...] = ()
    merge_radius_m: float = 0.35
    min_sightings: int = 1

    def __post_init__(self) -> None:
        _check(1 <= self.steps <= 72, "survey.steps", "must be in 1..72")
        _check(
            all(len(p) == 3 and all(math.isfinite(v) for v in p) for p in self.poses),
            "survey.poses",
            "each pose must be [x_m, y_m, theta_deg]",
        )
        _check(self.merge_radius_m > 0.0, "survey.merge_radius_m", "must be > 0")
        _check(self.min_sightings >= 1, "survey.min_sightings", "must be >= 1")


@dataclass(frozen=True)
class ExploreConfig:
    """Frontier exploration (`agent.explore`): the robot picks its own survey spots.

    enabled: after the turn where it stands (and any configured survey poses), drive to the
        nearest frontier of its own occupancy estimate and turn there, until no frontier is
        reachable (covered), `budget_s` (robot seconds, from the mission's start) is spent or
        `max_stations` turns were made.
    resolution_m / half_extent_m: the agent's grid (a square of ±half_extent_m round the start).
    inflate_m: how far from an occupied cell the base centre keeps (base radius + margin).
    min_frontier_cells: smaller frontier clusters are noise.
    cover_range_m: floor seen farther than this does not count as explored (objects there are
        too far for the segmentation: few points, cut by the pass-through).
    """

    enabled: bool = False
    budget_s: float = 900.0
    max_stations: int = 30
    resolution_m: float = 0.1
    half_extent_m: float = 12.0
    inflate_m: float = 0.25
    min_frontier_cells: int = 6
    cover_range_m: float = 2.5

    def __post_init__(self) -> None:
        _check(
            self.budget_s > 0 and math.isfinite(self.budget_s), "explore.budget_s", "must be > 0"
        )
        _check(0 <= self.max_stations <= 500, "explore.max_stations", "must be in 0..500")
        _check(0.02 <= self.resolution_m <= 0.5, "explore.resolution_m", "must be in [0.02, 0.5]")
        _check(
            1.0 <= self.half_extent_m <= 50.0 and self.half_extent_m / self.resolution_m <= 1000,
            "explore.half_extent_m",
            "must be in [1, 50] m and at most 1000 cells",
        )
        _check(0.0 <= self.inflate_m <= 1.0, "explore.inflate_m", "must be in [0, 1]")
        _check(self.min_frontier_cells >= 1, "explore.min_frontier_cells", "must be >= 1")
        _check(0.5 <= self.cover_range_m <= 10.0, "explore.cover_range_m", "must be in [0.5, 10]")


@dataclass(frozen=True)
class MissionConfig:
    """How the visits run (issue 18's shorter missions; each switch on its own).

    order: "greedy" (nearest object next, straight drives with detours round objects seen: the
        pinned baseline) or "tour" (a shortest tour over the objects on the robot's own grid —
        path lengths round every obstacle seen, nearest-neighbour then 2-opt — and grid paths
        to each viewpoint).
    skip_blocked: before driving to a viewpoint, check it on the grid: a viewpoint inside an
        obstacle seen or with no path to it is skipped at once (told to the edge as skipped)
        instead of being found out by a bump or a motion timeout.
    active: active recognition: after each view, the edge's interim answer (RC_INTERIM) decides
        whether the next viewpoint is worth driving to; `enough` skips the rest (sent as
        skipped views, so the result comes at once). interim_wait_s bounds the wait for it.
    """

    order: str = "greedy"
    skip_blocked: bool = False
    active: bool = False
    interim_wait_s: float = 2.0

    def __post_init__(self) -> None:
        _check(self.order in ("greedy", "tour"), "mission.order", "must be 'greedy' or 'tour'")
        _check(0.0 <= self.interim_wait_s <= 60.0, "mission.interim_wait_s", "must be in [0, 60]")


@dataclass(frozen=True)
class BatteryConfig:
    """Watching the Create 2's charge (OI packets 25/26; 21 charging state) and docking.

    enabled: between survey steps, exploration stations and objects, a charge below
        low_fraction of the capacity sends the robot home with the OI's Seek Dock (143); it
        waits there until resume_fraction, backs off the dock by undock_m and drives back to
        where it stopped; the mission goes on from there (objects already visited, views
        already sent are not repeated; a trip never splits an object's request, which the edge
        would fuse after its view timeout without the rest).
    dock_timeout_s / charge_timeout_s: robot seconds to reach the dock / to charge; past
        either the mission fails with a BatteryError (exit 1), never a hang.
    poll_s: wall seconds between battery reads while docking and charging.
    """

    enabled: bool = True
    low_fraction: float = 0.2
    resume_fraction: float = 0.9
    dock_timeout_s: float = 300.0
    charge_timeout_s: float = 14400.0
    undock_m: float = 0.3
    poll_s: float = 0.05

    def __post_init__(self) -> None:
        _check(
            0.0 < self.low_fraction < self.resume_fraction <= 1.0,
            "battery.low_fraction",
            "must satisfy 0 < low_fraction < resume_fraction <= 1",
        )
        _check(self.dock_timeout_s > 0, "battery.dock_timeout_s", "must be > 0")
        _check(self.charge_timeout_s > 0, "battery.charge_timeout_s", "must be > 0")
        _check(0.0 <= self.undock_m <= 1.0, "battery.undock_m", "must be in [0, 1]")
        _check(0.001 <= self.poll_s <= 5.0, "battery.poll_s", "must be in [0.001, 5]")


@dataclass(frozen=True)
class ScanConfig:
    """The depth-derived scan (`agent.scan.depth_scan`).

    rows: (first, last) fraction of the image height in the band; n_bins: ranges per scan;
    min_height_m / max_height_m: obstacle band above the floor; range_max_m: farthest range
    kept; stride: pixel subsampling (rows and columns); floor_free: a bin that saw floor
    (points below min_height_m) but no obstacle reports minus the farthest floor range (free
    space up to there, no hit) instead of 0.
    """

    rows: tuple[float, ...] = (0.0, 1.0)
    n_bins: int = 160
    min_height_m: float = 0.05
    max_height_m: float = 1.8
    range_max_m: float = 4.0
    stride: int = 2
    floor_free: bool = True

    def __post_init__(self) -> None:
        _check(
            len(self.rows) == 2 and 0.0 <= self.rows[0] < self.rows[1] <= 1.0,
            "scan.rows",
            "must be [first, last] with 0 <= first < last <= 1",
        )
        _check(8 <= self.n_bins <= 4096, "scan.n_bins", "must be in 8..4096")
        _check(self.max_height_m > self.min_height_m, "scan.max_height_m", "must be > min_height_m")
        _check(self.range_max_m > 0.0, "scan.range_max_m", "must be > 0")
        _check(1 <= self.stride <= 16, "scan.stride", "must be in 1..16")


@dataclass(frozen=True)
class LinkConfig:
    """The LCM link to the edge server (DESIGN.md §3).

    ack_timeout_s: wait for one view's acknowledgement before a re-send.
    max_resends: re-sends of one view without an acknowledgement (bounded).
    busy_backoff_s: wait after a BUSY acknowledgement before re-sending.
    result_timeout_s: wait for the fused result of one object after its last view.
    result_poll_s: while waiting, re-send an acknowledged view of the object this often (0 = never):
        a result lost on the way is sent again by the edge (its answer to the DUPLICATE), and an
        edge that forgot the request (restarted) gets the object's views again.
    t_tol_ms: how long the edge may wait for the public cloud (a duration).
    send_crop: attach the JPEG colour crop to every view.
    send_images: the 2D path: publish the full frame (image_t) on every capture.
    codec_resolution_m: codec step (m): the octree's voxel edge; the organized mode keeps every
        point within the same error (half a voxel diagonal) of its pixel's back-projection.
    codec_mode: "organized" (the depth image's pixel grid: 2.5-4x fewer bits than Draco at 1 mm,
        docs/codec.md) or "octree" (any cloud).
    heartbeat_s: status_t period.
    hub_token_file: file holding this robot's token for an off-loopback tcpq hub ("" = none;
        loopback hubs need none). docs/security.md.
    failover_urls: LCM URLs of the site's other edges, each its own endpoint (hub); empty = one
        edge. The link watches its edge's RC_STATUS heartbeat and, when none came for
        `failover_after_s`, moves to the next endpoint and re-sends the views of its open
        requests there (docs/scale.md, two edges for one site).
    failover_after_s: heartbeat silence before failing over (the edge beats every 1 s).
    """

    ack_timeout_s: float = 0.5
    max_resends: int = 3
    busy_backoff_s: float = 0.2
    result_timeout_s: float = 15.0
    result_poll_s: float = 4.0
    t_tol_ms: int = 2000
    send_crop: bool = True
    send_images: bool = False
    codec_resolution_m: float = 0.002
    codec_mode: str = "organized"
    heartbeat_s: float = 1.0
    crop_pad_px: int = 8
    hub_token_file: str = ""
    failover_urls: tuple[str, ...] = ()
    failover_after_s: float = 3.0

    def __post_init__(self) -> None:
        _check(0.0 < self.ack_timeout_s <= 60.0, "link.ack_timeout_s", "must be in (0, 60]")
        _check(0 <= self.max_resends <= 20, "link.max_resends", "must be in 0..20")
        _check(self.busy_backoff_s >= 0.0, "link.busy_backoff_s", "must be >= 0")
        _check(self.result_timeout_s > 0.0, "link.result_timeout_s", "must be > 0")
        _check(self.result_poll_s >= 0.0, "link.result_poll_s", "must be >= 0 (0 = never)")
        _check(0 <= self.t_tol_ms <= 600_000, "link.t_tol_ms", "must be in 0..600000")
        _check(
            0.0002 <= self.codec_resolution_m <= 0.05,
            "link.codec_resolution_m",
            "must be in [0.0002, 0.05]",
        )
        _check(
            self.codec_mode in ("organized", "octree"),
            "link.codec_mode",
            "must be 'organized' or 'octree'",
        )
        _check(0.05 <= self.heartbeat_s <= 60.0, "link.heartbeat_s", "must be in [0.05, 60]")
        _check(0 <= self.crop_pad_px <= 200, "link.crop_pad_px", "must be in 0..200")
        _check(
            all(isinstance(u, str) and u.split("://")[0] in ("memq", "tcpq", "udpm")
                for u in self.failover_urls),
            "link.failover_urls", "must be LCM URLs (tcpq://, udpm://, memq://)",
        )  # fmt: skip
        _check(
            0.2 <= self.failover_after_s <= 600.0, "link.failover_after_s", "must be in [0.2, 600]"
        )


@dataclass(frozen=True)
class BaseConfig:
    """The Create 2 base over its serial port (a real robot, or the emulator's pty).

    settle_s: wait after arriving at a viewpoint before capturing (wall seconds).
    time_scale: robot seconds per wall second (1 on a real robot; the emulator may run faster).
    stop_guard: start the wheel guard (agent.guard), which stops the base the moment the agent's
        process ends, kill -9 included.
    """

    port: str = "/dev/ttyUSB0"
    baud: int = 115200
    move_timeout_s: float = 30.0
    settle_s: float = 0.3
    time_scale: float = 1.0
    stop_guard: bool = True

    def __post_init__(self) -> None:
        _check(bool(self.port), "base.port", "must not be empty")
        _check(self.baud in (19200, 57600, 115200), "base.baud", "must be 19200/57600/115200")
        _check(self.move_timeout_s > 0.0, "base.move_timeout_s", "must be > 0")
        _check(self.settle_s >= 0.0, "base.settle_s", "must be >= 0")
        _check(0.1 <= self.time_scale <= 100.0, "base.time_scale", "must be in [0.1, 100]")


@dataclass(frozen=True)
class CameraConfig:
    """The RGB-D camera: `kind` is "replay" (a recorded TUM sequence at `path`), "remote"
    (the emulated robot's camera server at `address`, host:port) or "uvc" (a V4L2/UVC depth
    camera, `firmware_bridge.camera.uvc`: Z16 depth at `path` — a /dev/videoN node, a FIFO or a
    raw file —, optional infrared/colour at `color_path` in `color_format`, `intrinsics` =
    [width_px, height_px, fx, fy, cx, cy] and `depth_scale` metres per unit from the camera's
    calibration). The mount: height above the floor, downward tilt and forward offset of the
    optical centre."""

    kind: str = "replay"
    path: str = ""
    address: str = ""
    loop: bool = True
    height_m: float = 1.1
    tilt_deg: float = 40.0
    forward_m: float = 0.0
    color_path: str = ""
    color_format: str = "GREY"
    intrinsics: tuple[float, ...] = ()
    depth_scale: float = 0.001
    fps: int = 30

    def __post_init__(self) -> None:
        _check(
            self.kind in ("replay", "remote", "uvc"),
            "camera.kind",
            "must be 'replay', 'remote' or 'uvc'",
        )
        if self.kind in ("replay", "uvc"):
            _check(bool(self.path), "camera.path", f"is required when kind = '{self.kind}'")
        if self.kind == "uvc":
            k = self.intrinsics
            _check(len(k) == 6, "camera.intrinsics", "must be [width, height, fx, fy, cx, cy]")
            _check(
                all(v == int(v) and v > 0 for v in k[:2]) and k[2] > 0 and k[3] > 0,
                "camera.intrinsics",
                "width and height must be positive integers, fx and fy > 0",
            )
            _check(
                self.color_format in ("GREY", "YUYV", "RGB3", "BGR3"),
                "camera.color_format",
                "must be GREY, YUYV, RGB3 or BGR3",
            )
            _check(0.0 < self.depth_scale <= 0.1, "camera.depth_scale", "must be in (0, 0.1]")
            _check(1 <= self.fps <= 300, "camera.fps", "must be in [1, 300]")
        if self.kind == "remote":
            _check(":" in self.address, "camera.address", "must be host:port for kind = 'remote'")
        _check(0.05 <= self.height_m <= 3.0, "camera.height_m", "must be in [0.05, 3]")
        _check(-30.0 <= self.tilt_deg <= 90.0, "camera.tilt_deg", "must be in [-30, 90]")


@dataclass(frozen=True)
class AgentSection:
    """Identity and bus of this robot.

    repeat: run missions back to back; otherwise one mission, then idle (heartbeats) until stopped.
    stall_s: the systemd watchdog is no longer pinged when the mission made no progress (a
        capture, a finished motion, a link wait) for this long.
    log_file: also log to this file ("" = stderr only); log_max_bytes: rotate it at this size
        keeping log_backups old files (0 = never here: reopened when logrotate moves it).
    record_lcm: record every message the robot's bus carries during its missions into this LCM
        log (lcm-logger's format; "" = off); an existing file gets a numbered sibling. Teach a
        class from it with `robocloud label LOG --request ID --as LABEL` (docs/byo.md).
    """

    robot_id: str = "robot0"
    lcm_url: str = "tcpq://127.0.0.1:7700"
    log_level: str = "INFO"
    repeat: bool = False
    stall_s: float = 120.0
    log_file: str = ""
    log_max_bytes: int = 10 * 1024 * 1024
    log_backups: int = 5
    record_lcm: str = ""

    def __post_init__(self) -> None:
        _check(bool(self.robot_id), "agent.robot_id", "must not be empty")
        _check(self.log_max_bytes >= 0, "agent.log_max_bytes", "must be >= 0 (0: logrotate)")
        _check(self.log_backups >= 1, "agent.log_backups", "must be >= 1")
        _check(self.stall_s > 0.0, "agent.stall_s", "must be > 0")
        _check(
            self.lcm_url.split("://")[0] in ("memq", "tcpq", "udpm", "file"),
            "agent.lcm_url",
            "must be memq://, tcpq://, udpm:// or file://",
        )
        _check(
            self.log_level in ("DEBUG", "INFO", "WARNING", "ERROR"),
            "agent.log_level",
            "must be DEBUG, INFO, WARNING or ERROR",
        )


@dataclass(frozen=True)
class AgentConfig:
    """The whole agent configuration, one field per TOML table."""

    agent: AgentSection = field(default_factory=AgentSection)
    base: BaseConfig = field(default_factory=BaseConfig)
    camera: CameraConfig = field(default_factory=lambda: CameraConfig(path="."))
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    viewpoints: ViewpointConfig = field(default_factory=ViewpointConfig)
    survey: SurveyConfig = field(default_factory=SurveyConfig)
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    scan: ScanConfig = field(default_factory=ScanConfig)
    link: LinkConfig = field(default_factory=LinkConfig)


def _coerce(value: Any, tp: Any, name: str) -> Any:
    """Check one TOML value against a field's annotation; ints are accepted for floats."""
    origin = typing.get_origin(tp)
    if tp is bool:
        _check(isinstance(value, bool), name, f"must be a boolean, got {value!r}")
        return value
    if tp is int:
        _check(
            isinstance(value, int) and not isinstance(value, bool),
            name,
            f"must be an integer, got {value!r}",
        )
        return value
    if tp is float:
        _check(
            isinstance(value, int | float) and not isinstance(value, bool),
            name,
            f"must be a number, got {value!r}",
        )
        _check(math.isfinite(float(value)), name, "must be finite")
        return float(value)
    if tp is str:
        _check(isinstance(value, str), name, f"must be a string, got {value!r}")
        return value
    if origin is tuple:
        _check(isinstance(value, list), name, f"must be an array, got {value!r}")
        (inner, _ellipsis) = typing.get_args(tp)
        return tuple(_coerce(v, inner, f"{name}[{i}]") for i, v in enumerate(value))
    if isinstance(tp, types.UnionType):  # pragma: no cover - no optional fields yet
        raise ConfigError(f"{name}: unsupported type")
    raise ConfigError(f"{name}: unsupported type {tp!r}")  # pragma: no cover


def _build(cls: type[Any], table: Any, prefix: str) -> Any:
    _check(isinstance(table, dict), prefix, "must be a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for key in table:
        _check(key in known, f"{prefix}.{key}", "unknown setting")
    kwargs = {k: _coerce(v, hints[k], f"{prefix}.{k}") for k, v in table.items()}
    return cls(**kwargs)


def parse_config(data: dict[str, Any]) -> AgentConfig:
    """Build and validate an AgentConfig from a parsed TOML document."""
    hints = typing.get_type_hints(AgentConfig)
    known = {f.name for f in dataclasses.fields(AgentConfig)}
    for key in data:
        _check(key in known, key, "unknown table")
    sections = {k: _build(hints[k], v, k) for k, v in data.items()}
    return AgentConfig(**sections)


def load_config(path: str | Path) -> AgentConfig:
    """Read and validate a TOML configuration file; ConfigError names the bad field."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {path}: not valid TOML: {exc}") from exc
    return parse_config(data)
