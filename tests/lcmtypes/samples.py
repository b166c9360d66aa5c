"""Deterministic sample messages of every type, and their golden encodings.

python -m tests.lcmtypes.samples --write   # after a deliberate schema change
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from lcmtypes import robocloud as rc

GOLDEN = Path(__file__).parent / "golden"
GOLDEN_V1 = Path(__file__).parent / "golden_v1"  # protocol revision 1, as committed then
GOLDEN_V2 = Path(__file__).parent / "golden_v2"  # revision 2 of the types revision 3 changed


def header(seq: int = 7) -> Any:
    h = rc.header_t()
    h.robot_id, h.seq, h.utime = "robot-1", seq, 1_700_000_000_000_000
    h.protocol, h.sender_id = rc.header_t.PROTOCOL, "robot-1"
    return h


def pose() -> Any:
    p = rc.pose2d_t()
    p.x, p.y, p.theta = 1.25, -0.5, 0.75
    return p


def camera() -> Any:
    c = rc.camera_t()
    c.width, c.height, c.fx, c.fy, c.cx, c.cy = 640, 480, 525.0, 525.0, 319.5, 239.5
    c.base_from_camera = [float(i) for i in range(16)]
    return c


def view(cloud: bytes = b"RCOC\x01cloud", crop: bytes = b"RCIM\x01crop") -> Any:
    v = rc.view_t()
    v.header, v.request_id, v.object_id = header(), "robot-1/obj-3", 3
    v.view_index, v.view_count, v.attempt, v.view_angle = 1, 4, 0, 1.5707963267948966
    v.pose, v.camera, v.object_xyz, v.t_tol_ms = pose(), camera(), [2.0, 1.0, 0.1], 1500
    v.n_points = 1234
    v.cloud, v.cloud_size = cloud, len(cloud)
    v.crop_box = [10, 20, 110, 220]
    v.crop, v.crop_size = crop, len(crop)
    return v


def view_ack() -> Any:
    a = rc.view_ack_t()
    a.header, a.request_id, a.view_index = header(), "robot-1/obj-3", 1
    a.status, a.detail = rc.view_ack_t.STATUS_BUSY, "queue full"
    return a


def result() -> Any:
    r = rc.result_t()
    r.header, r.request_id, r.object_id = header(), "robot-1/obj-3", 3
    r.label, r.confidence, r.source = "mug", 0.875, rc.result_t.SOURCE_PUBLIC
    r.mission_label, r.mission_confidence = "other", 0.5
    r.winning_view, r.views_received, r.views_expected = 2, 4, 4
    r.object_xyz = [2.0, 1.0, 0.05]
    r.stage_names = ["decode", "descriptor", "classify", "public"]
    r.stage_ms = [1.5, 8.25, 0.5, 812.0]
    r.n_stages = len(r.stage_names)
    r.error_code, r.detail = rc.result_t.ERROR_NONE, ""
    r.map_status = rc.result_t.MAP_STORED
    return r


def image() -> Any:
    m = rc.image_t()
    m.header, m.frame_id, m.pose, m.camera, m.t_tol_ms = header(), 42, pose(), camera(), 900
    m.jpeg = b"RCIM\x01jpeg"
    m.jpeg_size = len(m.jpeg)
    m.depth = b"RCIM\x01png"
    m.depth_size = len(m.depth)
    return m


def scan() -> Any:
    s = rc.scan_t()
    s.header, s.pose, s.sensor_x, s.sensor_y = header(), pose(), 0.1, 0.0
    s.angle_min, s.angle_increment, s.range_min, s.range_max = -0.5, 0.25, 0.5, 4.0
    s.ranges = [1.0, 1.5, 0.0, -2.25, 3.5]
    s.n_ranges = len(s.ranges)
    s.sensor_z, s.top_slope = 1.25, 0.25
    s.heights = [0.5, 0.75, 0.0, 0.0, 0.0625]
    s.extents = [0.25, 0.0, 0.0, 0.0, 0.125]
    return s


def pose_msg() -> Any:
    m = rc.pose_t()
    m.header, m.pose, m.v, m.omega, m.frame = header(), pose(), 0.25, -0.125, "odom"
    return m


def status() -> Any:
    s = rc.status_t()
    s.header, s.daemon, s.state, s.uptime_s = header(), "edge", rc.status_t.STATE_READY, 12.5
    s.message = "ok"
    s.counter_names = ["views", "rejected"]
    s.counter_values = [100, 2]
    s.n_counters = 2
    return s


def interim() -> Any:
    m = rc.interim_t()
    m.header, m.request_id, m.object_id = header(), "robot-1/obj-3", 3
    m.view_index, m.views_answered, m.views_expected = 1, 2, 4
    m.label, m.confidence, m.doubtful, m.enough = "mug", 0.75, True, False
    m.detail = ""
    return m


def map_object() -> Any:
    m = rc.map_object_t()
    m.header, m.map_frame, m.instance_id = header(), "robot-1", 9
    m.label, m.source, m.confidence = "bowl", rc.result_t.SOURCE_MISSION, 1.0
    m.xyz, m.n_observations, m.removed = [3.0, -1.0, 0.0], 4, False
    return m


SAMPLES = {
    "header_t": header,
    "pose2d_t": pose,
    "camera_t": camera,
    "view_t": view,
    "view_ack_t": view_ack,
    "result_t": result,
    "image_t": image,
    "scan_t": scan,
    "pose_t": pose_msg,
    "status_t": status,
    "map_object_t": map_object,
    "interim_t": interim,
}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    for name, make in SAMPLES.items():
        data = make().encode()
        if args.write:
            (GOLDEN / f"{name}.hex").write_text(data.hex() + "\n")
        print(name, len(data))


if __name__ == "__main__":
    main()
