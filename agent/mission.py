"""The mission: survey for objects, then visit each one's universal viewpoint set.

    survey: turn in place through 360° in `survey.steps` steps (at the robot's position and at any
        configured survey poses), capture, segment, and merge the clusters' odometry-frame
        positions into candidates;
    visit:  for every candidate (greedy nearest-next), plan its viewpoints, drive round the circle
        to each, capture, segment, take the cluster nearest the expected position, compress it,
        send it with its colour crop (acknowledged, bounded re-sends), and finally await the fused
        result up to a bound. A viewpoint the base cannot reach (bump, timeout) or where the
        object is not seen is skipped and reported.
Every capture also publishes the pose, a depth-derived scan and, with the 2D path on, the image.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import math
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from agent.battery import DockingBase, DockingTrip, due
from agent.config import AgentConfig
from agent.errors import MissionAborted, PerceptionError
from agent.explore import ExploreGrid
from agent.link import ACKED, DUPLICATE, EdgeLink
from agent.messages import Stamper, image_msg, pose_msg, scan_msg, skipped_view_msg, view_msg
from agent.perception import ObjectCluster, Segmentation, segment
from agent.scan import ScanConfig, depth_scan
from agent.survey import (
    Candidate,
    CandidateMap,
    odom_from_base,
    path_length,
    tour_order,
    visit_order,
)
from agent.viewpoints import Viewpoint, arc_waypoints, detour, plan_viewpoints, view_range
from firmware_bridge.camera.base import DepthCamera, Frame, Mount
from firmware_bridge.errors import CameraError, LinkError, MotionError
from lcmtypes import channels
from lcmtypes.codec import encode as encode_cloud
from lcmtypes.codec import encode_organized
from lcmtypes.errors import CodecError
from lcmtypes.robocloud import header_t

log = logging.getLogger(__name__)
Pose = tuple[float, float, float]


class MobileBase(Protocol):
    """What the mission needs of the base (odometry frame; metres, radians)."""

    def pose(self) -> Pose: ...

    def rotate(self, angle_rad: float) -> None: ...

    def drive(self, distance_m: float) -> None: ...

    def go_to(self, x: float, y: float, theta: float) -> None: ...

    def stop(self) -> None: ...


#: view outcomes after which no view of that viewpoint reaches the edge
SKIPPED = frozenset({"unreachable", "sensor_error", "not_seen", "encode_error", "enough"})


@dataclass(frozen=True)
class ViewRecord:
    """One planned view: status sent | duplicate | no_ack | bad_payload | unreachable |
    not_seen | sensor_error | encode_error | enough (active recognition: not needed); sends
    (1 + re-sends); cloud bytes; points; CPU ms of the view's processing (capture decode, scan,
    segment, compress, message)."""

    index: int
    angle_rad: float
    status: str
    detail: str = ""
    sends: int = 0
    n_points: int = 0
    cloud_bytes: int = 0
    cpu_ms: float = 0.0


@dataclass(frozen=True)
class ObjectReport:
    """One object request: its views and the fused answer (label "" and result "timeout" when
    no result came within the bound)."""

    object_id: int
    request_id: str
    xyz: tuple[float, float, float]
    views: tuple[ViewRecord, ...]
    result: str
    label: str = ""
    source: int = -1
    confidence: float = 0.0
    error_code: int = 0


@dataclass(frozen=True)
class MissionReport:
    survey_frames: int
    candidates: int
    objects: tuple[ObjectReport, ...]


class Mission:
    """One robot's mission over a base, a camera and the edge link."""

    def __init__(
        self,
        config: AgentConfig,
        base: MobileBase,
        camera: DepthCamera,
        link: EdgeLink,
        stamper: Stamper,
        *,
        run_id: str = "",
        scan_config: ScanConfig | None = None,
    ) -> None:
        self.cfg = config
        self.base = base
        self.camera = camera
        self.link = link
        self.stamper = stamper
        self.base_run_id = run_id or f"{int(time.time() * 1000):x}"
        self.run_id = self.base_run_id
        self.runs = 0  # missions run; with `repeat` each one gets its own run id
        self.scan_cfg = scan_config or config.scan
        c = config.camera
        self.mount = Mount(c.height_m, math.radians(c.tilt_deg), c.forward_m)
        self.counters: Counter[str] = Counter()
        self.known: list[Candidate] = []  # the survey's objects: obstacles to drive around
        self.state = "starting"
        self.stopping = threading.Event()
        self.last_progress = time.monotonic()
        self._frame_id = 0
        ex = config.explore
        self.grid = ExploreGrid(
            ex.resolution_m,
            ex.half_extent_m,
            ex.inflate_m,
            ex.min_frontier_cells,
            cover_range_m=ex.cover_range_m,
        )
        self.times: dict[str, float] = {}  # robot seconds per phase (wall s x time scale)
        self._t0 = time.monotonic()
        self.dock: DockingBase | None = base if isinstance(base, DockingBase) else None
        self._trips_at_start = 0

    def robot_s(self) -> float:
        """Robot seconds since the mission started (the base's time scale applied)."""
        return (time.monotonic() - self._t0) * self.cfg.base.time_scale

    def _timed(self, phase: str, t_wall0: float) -> None:
        dt = (time.monotonic() - t_wall0) * self.cfg.base.time_scale
        self.times[phase] = self.times.get(phase, 0.0) + dt

    def progress(self) -> None:
        """Mark liveness (the daemon stops its watchdog pings when this goes stale); raise
        MissionAborted once a stop was requested."""
        self.last_progress = time.monotonic()
        if self.stopping.is_set():
            raise MissionAborted("stop requested")

    # --- sensing -------------------------------------------------------------------------------
    def capture(self) -> tuple[Frame, Pose]:
        """Read a frame (with the configured mount), publish pose, scan and maybe the image."""
        self.progress()
        frame = dataclasses.replace(self.camera.read(), mount=self.mount)
        pose = self.base.pose()
        self._frame_id += 1
        self.counters["frames"] += 1
        st = self.stamper
        self.link.publish(channels.RC_POSE, pose_msg(st.header(channels.RC_POSE), pose))
        scan = depth_scan(frame, self.scan_cfg)
        self.grid.mark_free(pose[0], pose[1], self.cfg.viewpoints.base_radius_m)
        self.grid.integrate(pose, scan)
        sensor = (self.mount.forward_m, 0.0)
        self.link.publish(
            channels.RC_SCAN, scan_msg(st.header(channels.RC_SCAN), pose, scan, sensor)
        )
        if self.cfg.link.send_images:
            msg = image_msg(
                st.header(channels.RC_IMAGE), self._frame_id, pose, frame, self.cfg.link.t_tol_ms
            )
            self.link.publish(channels.RC_IMAGE, msg)
        return frame, pose

    def _move(self, action: str, fn: object, *args: float) -> str:
        """Run one motion primitive; '' on success, else the reason (the base is stopped).

        A lost serial link counts like a bump: the driver reconnects in the background, the
        mission skips this step and goes on (DESIGN.md §8: survive serial disconnects)."""
        self.progress()
        try:
            fn(*args)  # type: ignore[operator]
        except (MotionError, LinkError) as exc:
            self.progress()  # a stop request aborts primitives with MotionError: re-raise it
            self.counters["motion_failures"] += 1
            log.warning("%s failed: %s", action, exc)
            try:  # whatever stopped the base is just ahead of it: on the robot's own map
                x, y, th = self.base.pose()
                ahead = self.cfg.viewpoints.base_radius_m + 0.08
                self.grid.mark_blocked(x + ahead * math.cos(th), y + ahead * math.sin(th))
            except (MotionError, LinkError):
                pass
            try:
                self.base.stop()
                self.base.drive(-0.15)  # back off a bump before trying elsewhere
            except (MotionError, LinkError) as exc2:
                log.warning("backing off failed: %s", exc2)
            return f"{type(exc).__name__}: {exc}"
        self.progress()
        return ""

    def _sense(self) -> tuple[Frame, Pose, Segmentation] | str:
        """Capture and segment; a camera failure or a malformed frame is counted, logged and
        returned as the reason (the mission goes on)."""
        try:
            frame, pose = self.capture()
            return frame, pose, segment(frame, self.cfg.perception)
        except CameraError as exc:
            self.counters["camera_errors"] += 1
            log.warning("camera: %s", exc)
            return f"{type(exc).__name__}: {exc}"
        except PerceptionError as exc:
            self.counters["bad_frames"] += 1
            log.warning("frame not segmented: %s", exc)
            return f"PerceptionError: {exc}"

    # --- battery -------------------------------------------------------------------------------
    def check_battery(self) -> None:
        """At a safe point: if the charge is low, go home, charge, and come back to this pose
        (`agent.battery`); the mission then goes on where it stopped."""
        if self.dock is None or not due(self.dock.battery(), self.cfg.battery):
            return
        t_wall0 = time.monotonic()
        back = self.base.pose()
        prev_state = self.state
        self.state = "docking"
        self.counters["docking_trips"] += 1
        trip = DockingTrip(self.dock, self.cfg.battery, self.robot_s, self.progress).run()
        self.state = "undocking"
        if self.cfg.battery.undock_m > 0:
            self._move("undock", self.base.drive, -self.cfg.battery.undock_m)
        here = self.base.pose()
        planned = self.grid.path_to((here[0], here[1]), (back[0], back[1]))
        path = planned[0] if planned is not None else ((back[0], back[1]),)
        if not self._follow(tuple(path), "back from the dock"):
            self.counters["dock_return_failures"] += 1
        self._move("back from the dock", self.base.go_to, *back)
        self._timed("dock", t_wall0)
        log.info(
            "battery: trip %d done (%.0f %% -> %.0f %%, %.1f s to the dock, %.1f s charging); "
            "back at (%.2f, %.2f), resuming",
            self.counters["docking_trips"], 100 * trip.left_at, 100 * trip.resumed_at,
            trip.to_dock_s, trip.charge_s, back[0], back[1],
        )  # fmt: skip
        self.state = prev_state

    # --- survey --------------------------------------------------------------------------------
    def survey(self) -> list[Candidate]:
        t_wall0 = time.monotonic()
        self.state = "surveying"
        found = CandidateMap(self.cfg.survey.merge_radius_m)
        poses = [(p[0], p[1], math.radians(p[2])) for p in self.cfg.survey.poses]
        stations: list[Pose | None] = [None, *poses] if not poses else list(poses)
        for station in stations:
            if station is not None and self._move("survey go_to", self.base.go_to, *station):
                continue
            self._turn(found)
        if self.cfg.explore.enabled:
            self.explore(found)
        cands = found.confirmed(self.cfg.survey.min_sightings)
        log.info("survey: %d candidates (%d seen)", len(cands), len(found.candidates))
        self._timed("survey", t_wall0)
        return cands

    def _turn(self, found: CandidateMap) -> None:
        """Turn in place through 360° in `survey.steps` captures, adding what is seen."""
        steps = self.cfg.survey.steps
        for i in range(steps):
            self.check_battery()
            got = self._sense()
            self.counters["survey_frames"] += 1
            objs = got[2].objects if isinstance(got, tuple) else ()
            pose = got[1] if isinstance(got, tuple) else self.base.pose()
            for obj in objs:
                if obj.truncated:  # cut by the image border or the pass-through range
                    continue
                xyz = odom_from_base(pose, obj.centroid_base)
                found.add(xyz, obj.n_points, obj.support, tuple(obj.extent_m.tolist()))
            if i < steps - 1:
                self._move("survey rotate", self.base.rotate, 2.0 * math.pi / steps)

    def explore(self, found: CandidateMap) -> None:
        """Frontier exploration (`agent.explore`): drive to the next frontier and turn there,
        until none is reachable, the budget is spent or `max_stations` turns were made. A leg
        that fails (bump, timeout) leaves its obstacle on the grid; a goal that cannot be
        reached is marked so that it is not chosen again."""
        ex = self.cfg.explore
        stations = 0
        visited: list[tuple[float, float]] = []
        why = "no frontier left"
        while True:
            if stations >= ex.max_stations:
                why = f"{stations} stations"
                break
            if self.robot_s() >= ex.budget_s:
                why = f"budget {ex.budget_s:.0f} s spent"
                break
            self.check_battery()
            here = self.base.pose()
            goal = self.grid.next_goal((here[0], here[1]), visited=tuple(visited))
            if goal is None:
                break
            self.state = f"exploring: station {stations + 1} ({goal.x:.1f}, {goal.y:.1f})"
            log.info(
                "explore: frontier of %d cells at (%.2f, %.2f), path %.1f m in %d legs",
                goal.cluster_cells, goal.x, goal.y, goal.length_m, len(goal.path),
            )  # fmt: skip
            if not self._follow(goal.path, "explore"):
                self.counters["explore_failed_goals"] += 1
                visited.append((goal.x, goal.y))  # not chosen again
                continue
            stations += 1
            self.counters["explore_stations"] += 1
            visited.append((goal.x, goal.y))
            self._turn(found)
        log.info(
            "explore: done after %d stations (%s); %.1f m2 known, %d candidates seen",
            stations, why, self.grid.known_area_m2(), len(found.candidates),
        )  # fmt: skip

    def _follow(self, path: tuple[tuple[float, float], ...], what: str) -> bool:
        """Drive along waypoints (each leg faces along itself); False at the first failure."""
        here = self.base.pose()
        prev = (here[0], here[1])
        for x, y in path:
            if math.hypot(x - prev[0], y - prev[1]) < 0.02:
                continue
            th = math.atan2(y - prev[1], x - prev[0])
            if self._move(f"{what} go_to", self.base.go_to, x, y, th):
                return False
            prev = (x, y)
        return True

    # --- visits --------------------------------------------------------------------------------
    def _nearest(
        self, objs: tuple[ObjectCluster, ...], pose: Pose, xy: tuple[float, float]
    ) -> tuple[ObjectCluster | None, tuple[float, float, float]]:
        best, best_d, best_xyz = None, self.cfg.viewpoints.match_radius_m, (0.0, 0.0, 0.0)
        for obj in objs:
            xyz = odom_from_base(pose, obj.centroid_base)
            d = math.hypot(xyz[0] - xy[0], xyz[1] - xy[1])
            if d <= best_d:
                best, best_d, best_xyz = obj, d, xyz
        return best, best_xyz

    def _legs(self, cand: Candidate, vp: Viewpoint) -> tuple[tuple[float, float, float], ...] | str:
        """The base poses to drive through to the viewpoint, or why it is skipped unvisited.

        greedy: round the viewpoint circle (`arc_waypoints`) with detours round the objects
        seen; tour: the grid path round every obstacle seen. skip_blocked: a viewpoint the
        robot's grid shows inside an obstacle or cut off is skipped before driving."""
        here = self.base.pose()
        obj_xy = (cand.xyz[0], cand.xyz[1])
        mc = self.cfg.mission
        planned = None
        if mc.skip_blocked or mc.order == "tour":
            planned = self.grid.path_to((here[0], here[1]), (vp.x, vp.y))
            if planned is None and mc.skip_blocked:
                return "blocked or cut off on the robot's grid"
        if mc.order == "tour" and planned is not None:
            pts = [(here[0], here[1]), *planned[0]]
            legs = [
                (b[0], b[1], math.atan2(b[1] - a[1], b[0] - a[0]))
                for a, b in itertools.pairwise(pts)
                if math.hypot(b[0] - a[0], b[1] - a[1]) >= 0.02
            ]
            return (*legs, (vp.x, vp.y, vp.theta))
        arc = arc_waypoints(obj_xy, (here[0], here[1]), vp)
        others = [(c.xyz[0], c.xyz[1]) for c in self.known if c.object_id != cand.object_id]
        around = detour((here[0], here[1]), (arc[0][0], arc[0][1]), others)
        out: list[tuple[float, float, float]] = []
        prev = (here[0], here[1])
        for x, y in around:  # face along the leg; the arc's poses face the object
            out.append((x, y, math.atan2(y - prev[1], x - prev[0])))
            prev = (x, y)
        return (*out, *arc)

    def _view(self, cand: Candidate, request_id: str, vp: Viewpoint, count: int) -> ViewRecord:
        obj_xy = (cand.xyz[0], cand.xyz[1])
        t_drive = time.monotonic()
        legs = self._legs(cand, vp)
        if isinstance(legs, str):
            self.counters["views_blocked"] += 1
            self._timed("drive", t_drive)
            return ViewRecord(vp.index, vp.angle_rad, "unreachable", legs)
        for wp in legs:
            why = self._move(f"go_to viewpoint {vp.index}", self.base.go_to, *wp)
            if why:
                self.counters["views_unreachable"] += 1
                self._timed("drive", t_drive)
                return ViewRecord(vp.index, vp.angle_rad, "unreachable", why)
        self._timed("drive", t_drive)
        if self.cfg.base.settle_s:
            time.sleep(self.cfg.base.settle_s)
        t0 = time.process_time()
        got = self._sense()
        if isinstance(got, str):
            return ViewRecord(vp.index, vp.angle_rad, "sensor_error", got)
        frame, pose, seg = got
        obj, xyz = self._nearest(seg.objects, pose, obj_xy)
        if obj is None:
            self.counters["views_not_seen"] += 1
            detail = (
                f"no cluster within {self.cfg.viewpoints.match_radius_m} m ({seg.report.status})"
            )
            return ViewRecord(vp.index, vp.angle_rad, "not_seen", detail)
        try:
            cloud = self._encode(frame, obj)
        except CodecError as exc:
            self.counters["encode_errors"] += 1
            log.warning("view %d: cloud of %d points not encoded: %s", vp.index, obj.n_points, exc)
            return ViewRecord(vp.index, vp.angle_rad, "encode_error", str(exc))
        msg = view_msg(
            header_t(),  # stamped by send_view
            request_id=request_id,
            object_id=cand.object_id,
            view_index=vp.index,
            view_count=count,
            view_angle=vp.angle_rad,
            pose=pose,
            frame=frame,
            cluster=obj,
            object_xyz=xyz,
            t_tol_ms=self.cfg.link.t_tol_ms,
            cloud=cloud,
            crop_pad_px=self.cfg.link.crop_pad_px,
            with_crop=self.cfg.link.send_crop,
        )
        cpu_ms = (time.process_time() - t0) * 1e3
        t_wait = time.monotonic()
        out = self.link.send_view(msg)
        self._timed("wait", t_wait)
        self.counters["views_" + out.status] += 1
        status = "sent" if out.status == ACKED else out.status
        if out.status in (ACKED, DUPLICATE):
            status = "sent"
        return ViewRecord(
            vp.index, vp.angle_rad, status, out.detail, out.sends, obj.n_points, len(cloud), cpu_ms
        )

    def _encode(self, frame: Frame, obj: ObjectCluster) -> bytes:
        """The object's cloud through the project's codec (CodecError on failure)."""
        step = self.cfg.link.codec_resolution_m
        if self.cfg.link.codec_mode == "octree":
            return encode_cloud(obj.points_cam, obj.colors, resolution=step)
        mask = np.zeros(frame.depth.size, dtype=bool)
        mask[obj.pixel_index] = True
        return encode_organized(
            frame.depth,
            frame.color,
            intrinsics=frame.intrinsics,
            mask=mask.reshape(frame.depth.shape),
            max_error=step * math.sqrt(3.0) / 2.0,
        )

    def _tell_skipped(
        self, cand: Candidate, request_id: str, vp: Viewpoint, count: int, rec: ViewRecord
    ) -> None:
        """Tell the edge a planned view will not come, so it fuses without waiting for it."""
        msg = skipped_view_msg(
            header_t(),
            request_id=request_id,
            object_id=cand.object_id,
            view_index=vp.index,
            view_count=count,
            view_angle=vp.angle_rad,
            pose=self.base.pose(),
            reason=f"{rec.status}: {rec.detail}",
        )
        out = self.link.send_view(msg)
        self.counters["skips_" + out.status] += 1

    def view_range(self, cand: Candidate) -> float:
        """The candidate's viewpoint range from its size in the survey (`viewpoints.range_mode`)."""
        ext = cand.extent_m
        return view_range(
            max(ext), ext[2], self.cfg.viewpoints, self.mount, self.cfg.perception.near_m
        )

    def obstacles(self, cand: Candidate) -> list[tuple[float, float, float]]:
        """The other objects of the survey as (x, y, radius) for the reachability check."""
        return [
            (c.xyz[0], c.xyz[1], max(c.extent_m[0], c.extent_m[1]) / 2.0)
            for c in self.known
            if c.object_id != cand.object_id
        ]

    def visit(self, cand: Candidate) -> ObjectReport:
        request_id = f"{self.stamper.robot_id}-{self.run_id}-{cand.object_id}"
        here = self.base.pose()
        free = None
        if self.cfg.mission.skip_blocked:  # shift viewpoints off what the grid shows occupied
            trav = self.grid.traversable()

            def free(x: float, y: float) -> bool:
                return self.grid.is_traversable(x, y, trav)

        vps = plan_viewpoints(
            (cand.xyz[0], cand.xyz[1]),
            (here[0], here[1]),
            self.cfg.viewpoints,
            self.mount.forward_m,
            radius_m=self.view_range(cand),
            obstacles=self.obstacles(cand),
            max_shift_deg=60.0 if free is not None else 45.0,
            free=free,
        )
        self.link.open_request(request_id)
        views: list[ViewRecord] = []
        enough = None
        for k, vp in enumerate(vps):
            if (
                enough is None
                and self.cfg.mission.active
                and any(v.status == "sent" for v in views)
            ):
                t_wait = time.monotonic()
                m = self.link.await_interim(request_id, k, self.cfg.mission.interim_wait_s)
                self._timed("wait", t_wait)
                if m is not None and m.enough:
                    enough = m
                    self.counters["active_stops"] += 1
                    log.info(
                        "object %d: enough after %d of %d views (%s, %.2f): the rest skipped",
                        cand.object_id, k, len(vps), m.label, m.confidence,
                    )  # fmt: skip
            self.state = f"object {cand.object_id} view {vp.index + 1}/{len(vps)}"
            if enough is not None:
                rec = ViewRecord(vp.index, vp.angle_rad, "enough", f"interim {enough.label}")
                self.counters["views_enough"] += 1
            else:
                rec = self._view(cand, request_id, vp, len(vps))
            if rec.status in SKIPPED:
                self._tell_skipped(cand, request_id, vp, len(vps), rec)
            log.info(
                "object %d view %d: %s %s cpu_ms=%.1f points=%d bytes=%d",
                cand.object_id,
                vp.index,
                rec.status,
                rec.detail,
                rec.cpu_ms,
                rec.n_points,
                rec.cloud_bytes,
            )
            views.append(rec)
        xyz = cand.xyz
        if not any(v.status == "sent" for v in views):
            self.link.close_request(request_id)
            return ObjectReport(cand.object_id, request_id, xyz, tuple(views), "no_views")
        self.state = f"object {cand.object_id}: awaiting result"
        t_wait = time.monotonic()
        res = self.link.await_result(request_id)
        self._timed("wait", t_wait)
        self.link.close_request(request_id)
        if res is None:
            log.warning(
                "object %d: no result within %.1f s", cand.object_id, self.cfg.link.result_timeout_s
            )
            return ObjectReport(cand.object_id, request_id, xyz, tuple(views), "timeout")
        log.info(
            "object %d: %s (source %d, Ψ %.2f)",
            cand.object_id,
            res.label,
            res.source,
            res.confidence,
        )
        return ObjectReport(
            cand.object_id,
            request_id,
            xyz,
            tuple(views),
            "ok" if res.error_code == 0 else "error",
            res.label,
            int(res.source),
            float(res.confidence),
            int(res.error_code),
        )

    def run(self) -> MissionReport:
        """One mission. Each repetition has its own run id (so its own request ids): the edge
        answers a request id once, and would take a repeated mission's views as re-sends."""
        self.runs += 1
        self.run_id = self.base_run_id if self.runs == 1 else f"{self.base_run_id}.{self.runs}"
        self._t0 = time.monotonic()
        self.times.clear()
        self._trips_at_start = self.counters["docking_trips"]
        cands = self.survey()
        self.known = list(cands)
        here = self.base.pose()
        if self.cfg.mission.order == "tour":
            order = self.tour(cands)
        else:
            order = visit_order(cands, (here[0], here[1]))
        t_visits = time.monotonic()
        reports = []
        for c in order:
            self.check_battery()  # between objects: a trip never splits an object's request
            reports.append(self.visit(c))
        self._timed("visits", t_visits)
        self.state = "done"
        summary = {
            "mission_s": round(self.robot_s(), 1),
            "times_s": {k: round(v, 1) for k, v in sorted(self.times.items())},
            "candidates": len(cands),
            "docking_trips": self.counters["docking_trips"] - self._trips_at_start,
            "views_sent": sum(v.status == "sent" for r in reports for v in r.views),
            "views_planned": sum(len(r.views) for r in reports),
            "counters": dict(sorted(self.counters.items())),
        }
        log.info("mission summary: %s", json.dumps(summary, sort_keys=True))
        return MissionReport(self.counters["survey_frames"], len(cands), tuple(reports))

    def tour(self, cands: list[Candidate]) -> list[Candidate]:
        """The visiting order as a short tour (`survey.tour_order`) over path lengths on the
        robot's grid: from the robot and between the reachable cells nearest each object
        (straight-line distance x 2 where the grid finds no path)."""
        if len(cands) <= 1:
            return list(cands)
        here = self.base.pose()
        trav = self.grid.traversable()
        d0, _ = self.grid.distances((here[0], here[1]), trav)
        reach = np.isfinite(d0)
        g = self.grid
        idx = np.arange(g.n) * g.res - g.half + g.res / 2
        anchors = []
        for c in cands:
            if reach.any():
                dd = (idx[None, :] - c.xyz[0]) ** 2 + (idx[:, None] - c.xyz[1]) ** 2
                r, q = np.unravel_index(np.argmin(np.where(reach, dd, np.inf)), dd.shape)
                anchors.append((int(r), int(q)))
            else:
                anchors.append(g.cell(c.xyz[0], c.xyz[1]))

        def fallback(i: int, j: int) -> float:
            a, b = cands[i].xyz, cands[j].xyz
            return 2.0 * math.hypot(a[0] - b[0], a[1] - b[1])

        n = len(cands)
        start = [
            float(d0[a]) if math.isfinite(d0[a]) else 2.0 * cands[j].horizontal_distance(here[:2])
            for j, a in enumerate(anchors)
        ]
        cost = [[0.0] * n for _ in range(n)]
        for i in range(n):
            di, _ = g.distances(g.centre(anchors[i]), trav)
            for j in range(n):
                if i != j:
                    v = float(di[anchors[j]])
                    cost[i][j] = v if math.isfinite(v) else fallback(i, j)
        order = tour_order(start, cost)
        greedy = [cands.index(c) for c in visit_order(cands, (here[0], here[1]))]
        log.info(
            "tour: %d objects, grid path %.1f m (greedy straight-line order: %.1f m on the grid)",
            n, path_length(order, start, cost), path_length(greedy, start, cost),
        )  # fmt: skip
        return [cands[i] for i in order]
