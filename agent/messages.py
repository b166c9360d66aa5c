"""Building the agent's LCM messages from frames, clusters and poses (pure apart from the clock).

Array lengths are always set from the data (a length field larger than its array would encode
silently truncated, DESIGN.md §10).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Mapping

import numpy as np

from agent.perception import ObjectCluster, crop_box
from agent.scan import Scan
from firmware_bridge.camera.base import Frame
from lcmtypes import images
from lcmtypes.robocloud import (
    camera_t,
    header_t,
    image_t,
    pose2d_t,
    pose_t,
    scan_t,
    status_t,
    view_t,
)

Pose = tuple[float, float, float]


class Stamper:
    """Headers with the robot id and a per-channel sequence number starting at 0."""

    def __init__(self, robot_id: str) -> None:
        self.robot_id = robot_id
        self._seq: Counter[str] = Counter()

    def header(self, channel: str) -> header_t:
        h = header_t()
        h.robot_id = self.robot_id
        h.protocol, h.sender_id = header_t.PROTOCOL, self.robot_id
        h.seq = self._seq[channel]
        self._seq[channel] += 1
        h.utime = int(time.time() * 1e6)
        return h


def pose2d(pose: Pose) -> pose2d_t:
    p = pose2d_t()
    p.x, p.y, p.theta = (float(v) for v in pose)
    return p


def camera_msg(frame: Frame) -> camera_t:
    intr = frame.intrinsics
    c = camera_t()
    c.width, c.height = intr.width, intr.height
    c.fx, c.fy, c.cx, c.cy = intr.fx, intr.fy, intr.cx, intr.cy
    c.base_from_camera = [float(v) for v in frame.mount.base_from_camera().reshape(-1)]
    return c


def view_msg(
    header: header_t,
    *,
    request_id: str,
    object_id: int,
    view_index: int,
    view_count: int,
    view_angle: float,
    pose: Pose,
    frame: Frame,
    cluster: ObjectCluster,
    object_xyz: tuple[float, float, float],
    t_tol_ms: int,
    cloud: bytes,
    crop_pad_px: int,
    with_crop: bool,
    jpeg_quality: int = 85,
) -> view_t:
    """One view of one object; the colour crop is the cluster's box grown by crop_pad_px."""
    m = view_t()
    m.header = header
    m.request_id = request_id
    m.object_id = int(object_id)
    m.view_index = int(view_index)
    m.view_count = int(view_count)
    m.attempt = 0
    m.view_angle = float(view_angle)
    m.pose = pose2d(pose)
    m.camera = camera_msg(frame)
    m.object_xyz = [float(v) for v in object_xyz]
    m.t_tol_ms = int(t_tol_ms)
    m.n_points = cluster.n_points
    m.cloud = cloud
    m.cloud_size = len(cloud)
    box = crop_box(cluster.box, crop_pad_px, frame.intrinsics.width, frame.intrinsics.height)
    m.crop_box = list(box)
    crop = b""
    if with_crop:
        x0, y0, x1, y1 = box
        crop = images.encode_jpeg(np.ascontiguousarray(frame.color[y0:y1, x0:x1]), jpeg_quality)
    m.crop = crop
    m.crop_size = len(crop)
    return m


def skipped_view_msg(
    header: header_t,
    *,
    request_id: str,
    object_id: int,
    view_index: int,
    view_count: int,
    view_angle: float,
    pose: Pose,
    reason: str,
) -> view_t:
    """A placeholder for a planned viewpoint that gave no view, so the edge fuses without
    waiting for it (no cloud, no crop; `skip_reason` says why)."""
    m = view_t()
    m.header = header
    m.request_id = request_id
    m.object_id = int(object_id)
    m.view_index = int(view_index)
    m.view_count = int(view_count)
    m.view_angle = float(view_angle)
    m.pose = pose2d(pose)
    m.skipped = 1
    m.skip_reason = reason[:200]
    m.cloud, m.cloud_size, m.crop, m.crop_size = b"", 0, b"", 0
    return m


def scan_msg(header: header_t, pose: Pose, scan: Scan, sensor_xy: tuple[float, float]) -> scan_t:
    m = scan_t()
    m.header = header
    m.pose = pose2d(pose)
    m.sensor_x, m.sensor_y = float(sensor_xy[0]), float(sensor_xy[1])
    m.angle_min = float(scan.angle_min)
    m.angle_increment = float(scan.angle_increment)
    m.range_min = float(scan.range_min)
    m.range_max = float(scan.range_max)
    m.ranges = [float(v) for v in scan.ranges]
    m.n_ranges = len(m.ranges)
    m.sensor_z, m.top_slope = float(scan.sensor_z), float(scan.top_slope)
    n = m.n_ranges  # counts from the data: a missing array is sent as zeros
    m.heights = [float(v) for v in scan.heights] if scan.heights is not None else [0.0] * n
    m.extents = [float(v) for v in scan.extents] if scan.extents is not None else [0.0] * n
    if len(m.heights) != n or len(m.extents) != n:
        raise ValueError(f"scan has {n} ranges, {len(m.heights)} heights, {len(m.extents)} extents")
    return m


def pose_msg(header: header_t, pose: Pose, v: float = 0.0, omega: float = 0.0) -> pose_t:
    m = pose_t()
    m.header = header
    m.pose = pose2d(pose)
    m.v, m.omega = float(v), float(omega)
    m.frame = "odom"
    return m


def status_msg(
    header: header_t, state: int, uptime_s: float, message: str, counters: Mapping[str, int]
) -> status_t:
    m = status_t()
    m.header = header
    m.daemon = "agent"
    m.state = int(state)
    m.uptime_s = float(uptime_s)
    m.message = message
    names = sorted(counters)
    m.counter_names = names
    m.counter_values = [int(counters[n]) for n in names]
    m.n_counters = len(names)
    return m


def image_msg(header: header_t, frame_id: int, pose: Pose, frame: Frame, t_tol_ms: int) -> image_t:
    """The full frame for the 2D path: JPEG colour + 16-bit PNG depth + camera + pose."""
    m = image_t()
    m.header = header
    m.frame_id = int(frame_id)
    m.pose = pose2d(pose)
    m.camera = camera_msg(frame)
    m.t_tol_ms = int(t_tol_ms)
    m.jpeg = images.encode_jpeg(frame.color)
    m.jpeg_size = len(m.jpeg)
    m.depth = images.encode_depth_png(frame.depth)
    m.depth_size = len(m.depth)
    return m
