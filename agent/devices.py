"""The composition root's device side: the Create 2 base and the camera, from config.

`Create2Base` adapts `firmware_bridge.oi.Create2` to the mission's `MobileBase` protocol (the
driver's pose is a property; the mission wants plain (x, y, theta) tuples).
"""

from __future__ import annotations

import math

from agent.battery import BatteryState
from agent.config import BaseConfig, CameraConfig
from firmware_bridge.camera.base import DepthCamera, Intrinsics, Mount
from firmware_bridge.oi.driver import Create2

Pose = tuple[float, float, float]


class Create2Base:
    """A connected Create 2 as a `MobileBase` (odometry frame; metres, radians)."""

    def __init__(self, driver: Create2) -> None:
        self.driver = driver

    def pose(self) -> Pose:
        p = self.driver.pose
        return (float(p.x), float(p.y), float(p.theta))

    def rotate(self, angle_rad: float) -> None:
        self.driver.rotate(angle_rad)

    def drive(self, distance_m: float) -> None:
        self.driver.drive(distance_m)

    def go_to(self, x: float, y: float, theta: float) -> None:
        self.driver.go_to(x, y, theta)

    def stop(self) -> None:
        self.driver.stop()

    def battery(self) -> BatteryState:
        """The latest streamed charge / capacity (packets 25/26) and charging state (21)."""
        s = self.driver.sensors
        return BatteryState(s.charge_mah, s.capacity_mah, s.charging_state, int(s.mode))

    def seek_dock(self) -> None:
        self.driver.seek_dock()

    def close(self) -> None:
        self.driver.close()


def open_base(cfg: BaseConfig) -> Create2Base:
    """Connect to the base on cfg.port (raises firmware_bridge LinkError if nothing answers)."""
    driver = Create2(cfg.port, cfg.baud, time_scale=cfg.time_scale)
    driver.connect()
    return Create2Base(driver)


def open_camera(cfg: CameraConfig) -> DepthCamera:
    """The configured camera source (raises firmware_bridge CameraError subclasses)."""
    if cfg.kind == "replay":
        from firmware_bridge.camera.replay import ReplayCamera

        return ReplayCamera(cfg.path, loop=cfg.loop)
    if cfg.kind == "uvc":
        from firmware_bridge.camera.uvc import UvcDepthCamera, UvcSettings

        w, h, fx, fy, cx, cy = cfg.intrinsics
        k = Intrinsics(int(w), int(h), fx, fy, cx, cy)
        mount = Mount(cfg.height_m, math.radians(cfg.tilt_deg), cfg.forward_m)
        settings = UvcSettings(
            cfg.path, k, cfg.color_path, cfg.color_format, cfg.depth_scale, cfg.fps
        )
        return UvcDepthCamera(settings, mount=mount)
    from firmware_bridge.camera.remote import RemoteCamera

    return RemoteCamera(cfg.address)
