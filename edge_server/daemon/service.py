"""The edge service: LCM views in, recognition in a worker pool, fusion, the gate, results, map.

Everything here runs on the event loop except recognition (a process pool sized to the cores).
Every view is acknowledged on arrival: OK (queued), DUPLICATE (re-send of a view we have),
BUSY (the work queue is full — the agent re-sends later; nothing is dropped silently) or
BAD_PAYLOAD. Every request ends in exactly one result_t: a label, `unknown`, or an error code.
A result can still be lost on the way (udpm loss, a link down longer than the publish retries):
the agent re-sends an acknowledged view while it waits (its result poll), and a view of a request
already answered is acknowledged DUPLICATE *and* answered with the same result_t again (kept as
long as the request table remembers the request as done).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from edge_server.cloud.gate import (
    Decision,
    Latencies,
    LocalAnswer,
    PhaseTransition,
    Resolved,
    Route,
)
from edge_server.cloud.privacy import blur_jpeg
from edge_server.daemon.config import EdgeConfig
from edge_server.daemon.fairqueue import FairQueue
from edge_server.daemon.requests import Ack, Request, RequestTable
from edge_server.daemon.worker import ViewOutcome, detect_image, recognise
from edge_server.errors import EdgeError, WorkerPoolError
from edge_server.http.metrics import Registry
from edge_server.map.crops import Crop
from edge_server.map.localisation import CameraModel, Pose2D, camera_to_map
from edge_server.map.service import MapService
from edge_server.map.wire import map_object_msg
from edge_server.recognition import fuse
from edge_server.recognition.openset import Confidence, view_agreement_psi  # noqa: F401
from lcmtypes import channels, images
from lcmtypes import robocloud as rc
from lcmtypes.codec.header import parse as parse_codec_header
from lcmtypes.errors import CodecError, PayloadError
from lcmtypes.transport import Bus

log = logging.getLogger("edge_server.daemon")
SOURCES = {
    "mission": rc.result_t.SOURCE_MISSION,
    "public": rc.result_t.SOURCE_PUBLIC,
    "unknown": rc.result_t.SOURCE_UNKNOWN,
    "learned": rc.result_t.SOURCE_LEARNED,
}
MAX_VIEW_POINTS = 400_000
PUBLISH_TRIES = 8  # a failed result publish is re-tried with back-off: 0.1 s doubling, <= 2 s (7 s)


@dataclass(frozen=True)
class ViewMeta:
    """What the finishing step needs of a view besides its recognition outcome."""

    object_id: int
    pose: Pose2D
    camera: CameraModel | None
    crop: bytes
    t_tol_ms: float
    arrived_s: float


@dataclass(frozen=True)
class Job:
    robot: str
    request_id: str
    index: int
    cloud: bytes
    meta: ViewMeta


class EdgeService:
    """Wires the bus, the pool, the gate and the map. `start()` on the loop; `stop()` to drain."""

    def __init__(
        self,
        cfg: EdgeConfig,
        bus: Bus,
        pool: Executor,
        phase: PhaseTransition | None,
        map_service: MapService,
        registry: Registry,
        other_class: str,
        clock: Callable[[], float] = time.monotonic,
        knowledge: Any = None,
        confidence: Confidence | None = None,
    ) -> None:
        self.cfg, self.bus, self.pool, self.phase, self.map = cfg, bus, pool, phase, map_service
        self.kb = knowledge  # edge_server.knowledge.KnowledgeBase, or None (loop off)
        self.other_class = other_class
        # the 3D path's local confidence (work.psi; app.py loads it from the model card)
        self.confidence = confidence or Confidence("votes", None, 1.0, cfg.work.min_view_agreement)
        self.clock = clock
        self.table: RequestTable[tuple[ViewOutcome, ViewMeta]] = RequestTable(
            cfg.work.view_timeout_s,
            cfg.work.max_open_requests,
            max_open_per_robot=cfg.work.robot_open_requests,
        )
        # per-robot quotas, robots served in turn: a flooding robot gets the BUSY acks
        self.queue: FairQueue[Job] = FairQueue(cfg.work.queue_size, cfg.work.robot_queue_size)
        self.counters: Counter[str] = Counter()
        self.external_pose: dict[str, Pose2D] = {}
        self._images_in_flight = 0
        self._tasks: set[asyncio.Task[Any]] = set()
        self._seq: Counter[str] = Counter()
        # results of requests the table remembers as done, re-published to a robot's result poll
        self._answered: dict[tuple[str, str], Any] = {}
        self._answered_cap = 256
        self._wake = asyncio.Event()
        self.started = time.monotonic()
        self.viz: Any = None  # edge_server.viz.live.LiveViz when [viz] rerun_path is set
        m = registry
        self.m_views = m.counter("robocloud_views_total", "views received, by ack", ["ack"])
        self.m_results = m.counter("robocloud_results_total", "results sent, by source", ["source"])
        self.m_errors = m.counter(
            "robocloud_result_errors_total", "results with an error", ["code"]
        )
        self.m_view_ms = m.histogram("robocloud_view_ms", "decode+ESF+voter per view, ms")
        self.m_request_ms = m.histogram("robocloud_request_ms", "first view to result, ms")
        self.m_gate = m.counter("robocloud_gate_decisions_total", "gate routes", ["route"])
        self.m_cloud = m.counter("robocloud_cloud_unknown_total", "public-cloud failures", ["why"])
        m.gauge("robocloud_queue_depth", "views waiting for a worker").set_function(
            lambda: float(self.queue.qsize())
        )
        m.gauge("robocloud_open_requests", "objects in progress").set_function(
            lambda: float(len(self.table.open))
        )

    # ---- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.map.subscribe(self.on_map_change)
        self.bus.subscribe(channels.RC_VIEW, rc.view_t, self.on_view)
        self.bus.subscribe(channels.RC_SCAN, rc.scan_t, self.on_scan)
        self.bus.subscribe(channels.RC_POSE, rc.pose_t, self.on_pose)
        if self.cfg.work.detector_dir:
            self.bus.subscribe(channels.RC_IMAGE, rc.image_t, self.on_image)
        for _ in range(self.cfg.work.n_workers()):
            self._spawn(self._consume())
        self._spawn(self._ticker())
        self._spawn(self._heartbeat())

    def _spawn(self, coro: Any) -> asyncio.Task[Any]:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def stop(self) -> None:
        self.bus.close()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    def pool_state(self) -> str:
        """ "ready", "rebuilding" (a worker died; recognition resumes after the rebuild) or
        "failed" (the pool cannot be rebuilt). An executor without `state` is always ready."""
        return str(getattr(self.pool, "state", "ready"))

    def state(self) -> str:
        """The daemon's state for /healthz and RC_STATUS: failed / degraded / busy / ready."""
        pool = self.pool_state()
        if pool == "failed":
            return "failed"
        if pool != "ready":
            return "degraded"
        return "busy" if self.queue.full() else "ready"

    def status(self) -> dict[str, Any]:
        out = {
            "state": self.state(),
            "queue": self.queue.qsize(),
            "open_requests": len(self.table.open),
            "counters": dict(self.counters),
        }
        health = getattr(self.pool, "health", None)
        if callable(health):
            out["workers"] = health()
        return out

    # ---- LCM handlers (on the loop thread, quick) ---------------------------------------------
    def _header(self) -> Any:
        h = rc.header_t()
        h.robot_id, h.seq, h.utime = self.cfg.edge_id, self._seq["all"], int(time.time() * 1e6)
        h.protocol, h.sender_id = rc.header_t.PROTOCOL, self.cfg.edge_id
        self._seq["all"] += 1
        return h

    def _ack(self, view: Any, ack: Ack, detail: str) -> None:
        msg = rc.view_ack_t()
        msg.header = self._header()
        msg.header.robot_id = view.header.robot_id  # addressed to the robot that sent the view
        msg.request_id, msg.view_index, msg.status, msg.detail = (
            view.request_id,
            view.view_index,
            int(ack),
            detail,
        )
        self.m_views.labels(ack=ack.name.lower()).inc()
        self.counters[f"views_{ack.name.lower()}"] += 1
        try:
            self.bus.publish(channels.for_robot(channels.RC_VIEW_ACK, msg.header.robot_id), msg)
        except Exception as exc:  # the link is down: the agent re-sends, we answer DUPLICATE
            self.counters["acks_unsent"] += 1
            log.warning("ack of %s#%d not sent: %s", view.request_id, view.view_index, exc)

    def on_view(self, view: Any) -> None:
        robot, req, idx = str(view.header.robot_id), str(view.request_id), int(view.view_index)
        size = len(view.cloud) + len(view.crop)
        if size > self.cfg.work.max_view_bytes:  # refused before it takes a place anywhere
            self.counters["views_too_large"] += 1
            log.warning("view %s/%s#%d refused: %d bytes, over the cap of %d", robot, req, idx,
                        size, self.cfg.work.max_view_bytes)  # fmt: skip
            too_large = f"too large: {size} bytes, the cap is {self.cfg.work.max_view_bytes}"
            self._ack(view, Ack.BAD_PAYLOAD, too_large)
            return
        now = self.clock()
        ack, detail = self.table.admit(robot, req, idx, int(view.view_count), now)
        if ack is not Ack.OK:
            log.info("view %s/%s#%d: %s %s", robot, req, idx, ack.name, detail)
            self._ack(view, ack, detail)
            answered = self._answered.get((robot, req))
            if answered is not None and ack is Ack.DUPLICATE:  # the robot lost our result
                self._republish(answered)
            return
        meta = self._meta(view, robot, now)
        if view.skipped:
            reason = str(view.skip_reason)[:200]
            skip = ViewOutcome(None, "skipped", reason, None, 0, 0.0, 0.0)
            self.table.answer(robot, req, idx, (skip, meta))
            self._ack(view, Ack.OK, "")
            self._wake.set()
            return
        try:
            # O(1): the header only; the CRC, which reads the whole body, runs in the worker
            parse_codec_header(view.cloud, max_points=MAX_VIEW_POINTS,
                               max_output_bytes=MAX_VIEW_POINTS * 32, verify_crc=False)  # fmt: skip
            if meta.camera is None:
                raise PayloadError("camera model is invalid")
        except (CodecError, PayloadError) as exc:
            log.warning("view %s/%s#%d rejected: %s", robot, req, idx, exc)
            bad = ViewOutcome(None, "bad_payload", str(exc), None, 0, 0.0, 0.0)
            self.table.answer(robot, req, idx, (bad, meta))
            self._ack(view, Ack.BAD_PAYLOAD, str(exc))
            self._wake.set()
            return
        refused = self.queue.offer(robot, Job(robot, req, idx, bytes(view.cloud), meta))
        if refused is not None:
            self.table.forget_view(robot, req, idx)
            self.counters["views_busy_quota" if "quota" in refused else "views_busy_full"] += 1
            self._ack(view, Ack.BUSY, refused)
            return
        self._ack(view, Ack.OK, "")

    def _meta(self, view: Any, robot: str, now: float) -> ViewMeta:
        try:
            camera: CameraModel | None = CameraModel.from_lcm(view.camera)
        except EdgeError:
            camera = None
        try:
            pose = Pose2D.from_lcm(view.pose)
        except EdgeError:
            pose = Pose2D(0.0, 0.0, 0.0)
            camera = None
        if self.cfg.map.use_external_pose and robot in self.external_pose:
            pose = self.external_pose[robot]
        return ViewMeta(int(view.object_id), pose, camera, bytes(view.crop),
                        self._t_tol(int(view.t_tol_ms), robot), now)  # fmt: skip

    def _t_tol(self, asked_ms: int, robot: str) -> float:
        """A request's t_tol_ms, capped at work.max_t_tol_ms (counted) and at least 0."""
        cap = self.cfg.work.max_t_tol_ms
        if asked_ms > cap:
            self.counters["t_tol_capped"] += 1
            log.info("robot %s asked t_tol %d ms: capped at %d ms", robot, asked_ms, cap)
            return float(cap)
        return float(max(0, asked_ms))

    def on_image(self, img: Any) -> None:
        """The 2D path: a full frame; detection runs in the pool (images are not acknowledged:
        when the pool is saturated a frame is skipped, counted and logged)."""
        if self._images_in_flight >= self.cfg.work.n_workers():
            self.counters["images_skipped_busy"] += 1
            log.info("RC_IMAGE %s#%d skipped: workers busy", img.header.robot_id, img.frame_id)
            return
        try:
            camera = CameraModel.from_lcm(img.camera)
            pose = Pose2D.from_lcm(img.pose)
        except EdgeError as exc:
            self.counters["images_rejected"] += 1
            log.warning("RC_IMAGE from %s rejected: %s", img.header.robot_id, exc)
            return
        self._images_in_flight += 1
        self._spawn(self._image(img, camera, pose))

    async def _image(self, img: Any, camera: CameraModel, pose: Pose2D) -> None:
        robot = str(img.header.robot_id)
        loop = asyncio.get_running_loop()
        try:
            found, error = await loop.run_in_executor(
                self.pool, detect_image, bytes(img.jpeg), bytes(img.depth), camera, pose
            )
        except WorkerPoolError as exc:  # workers died or are down: this frame is lost, counted
            found, error = [], f"workers unavailable: {exc}"
        finally:
            self._images_in_flight -= 1
        if error:
            self.counters["images_rejected"] += 1
            log.warning("RC_IMAGE %s#%d: %s", robot, img.frame_id, error)
            return
        self.counters["images"] += 1
        for k, det in enumerate(found):
            if det.xyz is None:
                continue
            doubtful = det.psi < self.cfg.work.psi_thr_2d or det.is_other
            if doubtful and self.phase is not None and det.crop_jpeg:
                # the 2D threshold decided "doubtful"; the gate still decides on time (t_est)
                local = LocalAnswer(det.label, 0.0, det.is_other)
                t_tol = self._t_tol(int(img.t_tol_ms), robot)
                resolved = await self.phase.resolve(local, det.crop_jpeg, t_tol, robot=robot)
                label, source = resolved.label, SOURCES[resolved.source]
                conf = (
                    float(resolved.confidence or 0.0) if resolved.source != "mission" else det.psi
                )
            else:
                label, source, conf = det.label, rc.result_t.SOURCE_MISSION, det.psi
            try:
                await self.map.aadd_observation(
                    robot, self.map.frame_for(robot), label, source, conf, list(det.xyz), -1,
                    f"image-{img.frame_id}-{k}",
                )  # fmt: skip
            except EdgeError as exc:
                log.error("map: 2D observation not stored: %s", exc)

    def on_scan(self, scan: Any) -> None:
        self._spawn(self._scan(scan))

    async def _scan(self, scan: Any) -> None:
        try:
            await self.map.aadd_scan(scan, self.map.frame_for(str(scan.header.robot_id)))
        except EdgeError as exc:
            log.warning("scan from %s rejected: %s", scan.header.robot_id, exc)
            self.counters["scans_rejected"] += 1
            return
        if self.viz is not None:
            self.viz.scan(self.map.frame_for(str(scan.header.robot_id)))

    def on_pose(self, msg: Any) -> None:
        if self.viz is not None:
            with contextlib.suppress(EdgeError):
                self.viz.pose(str(msg.header.robot_id), Pose2D.from_lcm(msg.pose))
        if str(msg.frame) != "odom":
            try:
                self.external_pose[str(msg.header.robot_id)] = Pose2D.from_lcm(msg.pose)
            except EdgeError as exc:
                log.warning("pose from %s rejected: %s", msg.header.robot_id, exc)

    # ---- workers ------------------------------------------------------------------------------
    async def _consume(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            job = await self.queue.get()
            try:
                outcome = await loop.run_in_executor(
                    self.pool, recognise, job.cloud, job.index, MAX_VIEW_POINTS
                )
            except WorkerPoolError as exc:  # workers died (rebuilt) or cannot be rebuilt
                log.error("recognition of %s/%s#%d: %s", job.robot, job.request_id, job.index, exc)
                outcome = ViewOutcome(None, "unavailable", str(exc), None, 0, 0.0, 0.0)
            except Exception as exc:  # anything else: answer, never hang
                log.exception(
                    "recognition of %s/%s#%d failed", job.robot, job.request_id, job.index
                )
                outcome = ViewOutcome(None, "internal", str(exc), None, 0, 0.0, 0.0)
            if outcome.answer is not None:
                self.m_view_ms.observe(outcome.total_ms)
            self.table.answer(job.robot, job.request_id, job.index, (outcome, job.meta))
            self._wake.set()
            self._interim(job)

    def _interim(self, job: Job) -> None:
        """RC_INTERIM (protocol rev. 2): the request's answer so far, after each of its views but
        the last (the result follows that one at once), for active recognition (issue #18).

        enough: its views' share stays ≥ min_view_agreement even if every view still to come
        disagrees, and the label stays confident in that worst case (open-set: its confidence
        scaled by answered / expected views; votes: not doubtful and Ψ = 1, so no later view
        beats it on Ψ — one could still win by tying at Ψ = 1 with a larger vote margin). The
        robot that stops early accepts that risk (measured in #18)."""
        req = self.table.open.get((job.robot, job.request_id))
        if req is None or len(req.answers) >= req.expected:
            return
        done = [v for v in req.answers.values() if v is not None]
        answers = [self._now_known(o.answer) for o, _ in done if o.answer is not None]
        msg = rc.interim_t()
        msg.header = self._header()
        msg.header.robot_id = job.robot
        msg.request_id, msg.object_id, msg.view_index = (
            job.request_id,
            job.meta.object_id,
            job.index,
        )
        msg.views_answered, msg.views_expected = len(req.answers), req.expected
        msg.label, msg.confidence, msg.doubtful, msg.enough, msg.detail = "", 0.0, True, False, ""
        if answers:
            agree_min = self.cfg.work.min_view_agreement
            fused = self.confidence.fuse(answers)  # psi: the configured confidence
            labels = [a.label for a in answers]
            psi = fused.psi
            local = LocalAnswer(fused.label, psi, fused.label == self.other_class)
            share = labels.count(fused.label) / req.expected  # if every later view disagrees
            if self.confidence.method == "votes":
                strong = fuse(answers).psi >= 1.0  # the paper's Ψ of the answered views
                worst = local
            else:  # open-set: the confidence if every later view named another label
                strong = True
                worst = LocalAnswer(fused.label, psi * len(answers) / req.expected, local.is_other)
            if self.phase is not None:
                doubtful = self.phase.decide(local, job.meta.t_tol_ms).doubtful
                worst_doubtful = self.phase.decide(worst, job.meta.t_tol_ms).doubtful
            else:
                doubtful = worst_doubtful = local.is_other
            msg.label, msg.confidence, msg.doubtful = fused.label, float(psi), bool(doubtful)
            msg.enough = bool(not worst_doubtful and strong and share >= agree_min)
        else:
            msg.detail = "; ".join(sorted({o.error for o, _ in done}))[:200]
        try:
            self.bus.publish(channels.for_robot(channels.RC_INTERIM, job.robot), msg)
            self.counters["interims"] += 1
        except Exception as exc:  # advisory: the result still follows
            log.warning("RC_INTERIM of %s not sent: %s", job.request_id, exc)

    async def _ticker(self) -> None:
        while True:
            timeout = self.table.next_deadline(self.clock())
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), timeout=timeout if timeout else 0.5)
            self._wake.clear()
            for req in self.table.ready(self.clock()):
                self._spawn(self._finish(req))

    async def _heartbeat(self) -> None:
        from lcmtypes.systemd import sd_notify as notify

        states = {"ready": rc.status_t.STATE_READY, "busy": rc.status_t.STATE_BUSY}
        while True:
            state = self.state()
            msg = rc.status_t()
            msg.header = self._header()
            msg.daemon, msg.state = "edge", states.get(state, rc.status_t.STATE_DEGRADED)
            msg.uptime_s = time.monotonic() - self.started
            msg.message = "" if state in states else f"recognition workers {self.pool_state()}"
            names = sorted(self.counters)
            msg.counter_names, msg.counter_values = names, [int(self.counters[n]) for n in names]
            msg.n_counters = len(names)
            try:
                self.bus.publish(channels.RC_STATUS, msg)
            except Exception as exc:  # the link is down: the next beat tries again
                self.counters["status_unsent"] += 1
                log.warning("RC_STATUS not sent: %s", exc)
            if state != "failed":  # a pool that cannot be rebuilt: let systemd restart us
                notify("WATCHDOG=1")
            await asyncio.sleep(self.cfg.work.heartbeat_s)

    # ---- finishing a request ------------------------------------------------------------------
    async def _finish(self, req: Request[tuple[ViewOutcome, ViewMeta]]) -> None:
        """Exactly one result_t per request: whatever fails while finishing, the robot gets an
        answer (ERROR_UNAVAILABLE at worst), and a failing publish is re-tried."""
        try:
            res = await self._result(req)
        except Exception as exc:  # a storage error, a bug: answer anyway, say what failed
            log.exception("request %s/%s: finishing failed; answering with an error", *req.key)
            self.counters["finish_errors"] += 1
            res = self._error_result(req, f"the edge failed finishing: {type(exc).__name__}: {exc}")
        await self._send_result(res, req)

    def _error_result(self, req: Request[tuple[ViewOutcome, ViewMeta]], detail: str) -> Any:
        res = rc.result_t()
        res.header = self._header()
        res.header.robot_id, res.request_id = req.key
        views = [v for v in req.answers.values() if v is not None]
        res.object_id = views[0][1].object_id if views else 0
        res.label, res.source = "unknown", rc.result_t.SOURCE_UNKNOWN
        res.confidence, res.winning_view = 0.0, -1
        res.views_received = sum(o.error != "skipped" for o, _ in views)
        res.views_expected = req.expected
        res.stage_names, res.stage_ms = ["total"], [(self.clock() - req.first_s) * 1000.0]
        res.n_stages = 1
        res.error_code, res.detail = rc.result_t.ERROR_UNAVAILABLE, detail[:500]
        res.map_status = rc.result_t.MAP_NONE
        self.m_errors.labels(code=str(res.error_code)).inc()
        return res

    async def _send_result(self, res: Any, req: Request[tuple[ViewOutcome, ViewMeta]]) -> None:
        for attempt in range(PUBLISH_TRIES):
            try:
                self.bus.publish(channels.for_robot(channels.RC_RESULT, res.header.robot_id), res)
                break
            except Exception as exc:  # the link is down (hub gone, socket error): retry
                self.counters["result_publish_errors"] += 1
                if attempt == PUBLISH_TRIES - 1:
                    self.counters["results_unsent"] += 1
                    log.error("result of %s/%s not sent after %d tries: %s", *req.key,
                              PUBLISH_TRIES, exc)  # fmt: skip
                    return
                log.warning("result of %s/%s: publish failed (%s); retrying", *req.key, exc)
                await asyncio.sleep(min(2.0, 0.1 * 2**attempt))
        self.m_results.labels(source=_source_name(res.source)).inc()
        self.m_request_ms.observe((self.clock() - req.first_s) * 1000.0)
        self.counters["results"] += 1
        self._keep_answer(req.key, res)

    def _keep_answer(self, key: tuple[str, str], res: Any) -> None:
        """Keep a sent result for re-publication while the table remembers its request as done
        (pruned with the table: amortised O(1) per result)."""
        self._answered[key] = res
        if len(self._answered) > self._answered_cap:
            for k in [k for k in self._answered if k not in self.table.done]:
                del self._answered[k]
            self._answered_cap = max(256, 2 * len(self._answered))

    def _republish(self, res: Any) -> None:
        """The same result_t again (same header: the robot can tell a copy from a new answer)."""
        try:
            self.bus.publish(channels.for_robot(channels.RC_RESULT, res.header.robot_id), res)
            self.counters["results_republished"] += 1
        except Exception as exc:  # the link is down: the robot polls again
            self.counters["result_publish_errors"] += 1
            log.warning("result of %s re-sent in vain: %s", res.request_id, exc)

    async def _result(self, req: Request[tuple[ViewOutcome, ViewMeta]]) -> Any:
        robot, request_id = req.key
        views = {i: v for i, v in req.answers.items() if v is not None}
        good = [(i, o, m) for i, (o, m) in sorted(views.items()) if o.answer is not None]
        first = next(iter(views.values()))[1]
        res = rc.result_t()
        res.header = self._header()
        res.header.robot_id = robot
        res.request_id, res.object_id = request_id, first.object_id
        res.views_received = sum(o.error != "skipped" for o, _ in views.values())
        res.views_expected = req.expected
        stages: dict[str, float] = {}
        route: str | None = None  # the gate's, for the recording
        positions = self._positions(views.items())
        if not good:
            errors = {o.error for o, _ in views.values()}
            if errors <= {"skipped"}:
                res.error_code = rc.result_t.ERROR_NO_VIEWS
            elif errors <= {"bad_payload", "skipped"}:
                res.error_code = rc.result_t.ERROR_BAD_PAYLOAD
            elif "unavailable" in errors:  # workers died: asking again later may succeed
                res.error_code = rc.result_t.ERROR_UNAVAILABLE
            else:
                res.error_code = rc.result_t.ERROR_INTERNAL
            res.detail = "; ".join(sorted({o.detail for o, _ in views.values()}))[:500]
            res.label, res.source, res.confidence, res.winning_view = (
                "unknown",
                rc.result_t.SOURCE_UNKNOWN,
                0.0,
                -1,
            )
            res.mission_label, res.mission_confidence = "", 0.0
            self.m_errors.labels(code=str(res.error_code)).inc()
        else:
            answers = [self._now_known(o.answer) for _, o, _ in good if o.answer is not None]
            fused = self.confidence.fuse(answers)
            psi = fused.psi
            winner = next(m for i, _, m in good if i == fused.winning_view)
            stages["decode"] = float(np.mean([o.decode_ms for _, o, _ in good]))
            stages["recognise"] = float(np.mean([o.total_ms for _, o, _ in good]))
            clouds = [o.points for _, o, _ in good if o.points is not None]
            resolved = await self._resolve(fused.label, psi, winner, request_id, clouds, robot)
            if resolved.source == "public" and self.kb is not None and clouds:
                await self._teach(resolved, clouds, robot, request_id)
            stages["gate"] = resolved.latencies.queue_ms
            stages["public"] = resolved.latencies.public_ms
            source: str = resolved.source
            if (
                source == "mission"
                and self.kb is not None
                and fused.label not in self.kb.known  # known classes are never learned
                and self.kb.is_learned(fused.label)
            ):
                source = "learned"  # a retrained voter's learned label: not built-in knowledge
            res.label, res.source = (
                resolved.label,
                SOURCES.get(source, rc.result_t.SOURCE_LEARNED),
            )
            res.confidence = float(resolved.confidence or 0.0)
            res.mission_label, res.mission_confidence = fused.label, float(psi)
            res.winning_view = fused.winning_view
            res.error_code, res.detail = rc.result_t.ERROR_NONE, resolved.error or ""
            route = resolved.decision.route.value
            self.m_gate.labels(route=route).inc()
            if resolved.error:
                self.m_cloud.labels(why=resolved.error.split(":")[0]).inc()
        stages["total"] = (self.clock() - req.first_s) * 1000.0
        res.stage_names, res.stage_ms = list(stages), [float(v) for v in stages.values()]
        res.n_stages = len(stages)
        mean = np.mean([p for _, p in positions], axis=0) if positions else np.zeros(3)
        res.object_xyz = [float(v) for v in mean]
        # the observation is durable in the map before the robot hears the result, and the
        # result says whether it is (MAP_STORED) or the write failed (MAP_FAILED)
        res.map_status = rc.result_t.MAP_NONE
        if positions and res.error_code == rc.result_t.ERROR_NONE:
            failure, inst = await self._record(robot, request_id, res, positions)
            res.map_status = rc.result_t.MAP_FAILED if failure else rc.result_t.MAP_STORED
            if inst is not None:
                await self._keep_crop(inst.instance_id, request_id, res, views.items())
            if failure:
                res.detail = "; ".join(x for x in (res.detail, f"map: not stored: {failure}") if x)[
                    :500
                ]
        if self.viz is not None:
            self.viz.request(robot, request_id, views, res, route)
        return res

    def _now_known(self, answer: Any) -> Any:
        """A retrained voter names the learned labels it was trained with; one deleted or renamed
        since (or no longer accepted) must not stand: renamed → the new name, gone → the other
        class (so the object is doubtful and goes the doubtful way)."""
        if self.kb is None or answer.label in self.kb.known:
            return answer
        now = self.kb.voter_label(answer.label)
        if now == answer.label:
            return answer
        self.counters["voter_label_renamed" if now else "voter_label_gone"] += 1
        return replace(answer, label=now or self.other_class)

    async def _resolve(
        self,
        label: str,
        psi: float,
        winner: ViewMeta,
        request_id: str,
        clouds: list[Any],
        robot: str = "",
    ) -> Resolved:
        local = LocalAnswer(label, psi, label == self.other_class)
        if self.kb is not None and self.phase is not None and clouds:
            decision = self.phase.decide(local, winner.t_tol_ms)
            if decision.doubtful:
                hit = await self.kb.alookup(clouds, mission_doubtful=True)
                if hit is not None:  # learned from the public cloud before: no call, milliseconds
                    self.counters["learned_answers"] += 1
                    if hit.audit:
                        self._audit(local, winner, request_id, robot, clouds)
                    return Resolved(hit.label, hit.psi, "learned", decision, Latencies())  # type: ignore[arg-type]
        if self.phase is None:
            d = Decision(Route.KEEP_CONFIDENT, False, False, False, winner.t_tol_ms, float("inf"))
            return Resolved(label, psi, "mission", d, Latencies())
        try:
            crop = images.jpeg_body(winner.crop) if winner.crop else b""
        except PayloadError as exc:
            log.warning(
                "request %s: crop unusable (%s); the public cloud cannot be asked", request_id, exc
            )
            crop = b""
        t_tol = winner.t_tol_ms if crop else 0.0
        return await self.phase.resolve(local, crop, t_tol, robot=robot)  # per-robot caps

    def _audit(
        self, local: LocalAnswer, winner: ViewMeta, request_id: str, robot: str, clouds: list[Any]
    ) -> None:
        """learn.audit_every: this learned answer stands, and the public cloud is asked about the
        object in the background (under its own t_tol; the gate still decides) and its answer
        taught as `<request>#audit`, so that a label learned from wrong answers meets
        contradicting evidence (docs/knowledge.md)."""
        try:
            crop = images.jpeg_body(winner.crop) if winner.crop else b""
        except PayloadError:
            crop = b""
        if not crop or self.phase is None:
            self.counters["audits_skipped"] += 1
            return
        phase = self.phase

        async def run() -> None:
            try:
                r = await phase.resolve(local, crop, winner.t_tol_ms, robot=robot)
                self.counters["audits"] += 1
                if r.source == "public":
                    await self._teach(r, clouds, robot, f"{request_id}#audit")
            except Exception:  # an audit must never disturb the daemon
                log.exception("knowledge audit of %s failed", request_id)

        self._spawn(run())

    async def _teach(
        self, resolved: Resolved, clouds: list[Any], robot: str, request_id: str
    ) -> None:
        """Offer the public answer to the knowledge loop (its guards decide)."""
        try:
            out = await self.kb.ateach(
                resolved.label, self.cfg.cloud.service.kind, resolved.confidence, clouds,
                robot, request_id, time.time(), text=resolved.public_text,
            )  # fmt: skip
        except EdgeError as exc:
            log.warning("knowledge: %s not taught: %s", request_id, exc)
            return
        self.counters[f"taught_{out.status}"] += 1
        log.info(
            "knowledge: %s taught %r: %s %s", request_id, resolved.label, out.status, out.reason
        )

    @staticmethod
    def _positions(views: Any) -> list[tuple[int, list[float]]]:
        """(view index, object centre in the map frame) of every view that has points."""
        out = []
        for index, (outcome, meta) in views:
            if outcome.centroid_cam is None or meta.camera is None:
                continue
            xyz = camera_to_map(np.array([outcome.centroid_cam]), meta.camera, meta.pose)[0]
            out.append((int(index), [float(v) for v in xyz]))
        return out

    async def _record(
        self, robot: str, request_id: str, res: Any, views: list[tuple[int, list[float]]]
    ) -> tuple[str, Any]:
        """Store the observation; ("", its instance) when stored, else (what failed, None)
        (logged and counted)."""
        try:
            inst, _ = await self.map.aadd_views(
                robot, self.map.frame_for(robot), res.label, int(res.source),
                float(res.confidence), views, request_id,
            )  # fmt: skip
        except Exception as exc:  # EdgeError from the store, or anything SQLite raised
            log.error("map: observation of %s not stored: %s", request_id, exc)
            self.counters["map_errors"] += 1
            return f"{type(exc).__name__}: {exc}", None
        return "", inst

    async def _keep_crop(self, instance_id: int, request_id: str, res: Any, views: Any) -> None:
        """The winning view's crop becomes its map object's latest (memory only, bounded:
        map/crops.py), face-blurred first when `[cloud.privacy] blur_faces` is on — the same
        bytes the public cloud would get. A crop that is missing or does not decode is skipped
        (counted); it never fails the result."""
        try:
            with_crop = {int(i): m for i, (_, m) in views if m is not None and m.crop}
            if not with_crop:
                return
            index = int(res.winning_view) if int(res.winning_view) in with_crop else min(with_crop)
            jpeg = images.jpeg_body(with_crop[index].crop)
            faces = 0
            privacy = self.cfg.cloud.privacy
            if privacy.blur_faces:
                jpeg, faces = await asyncio.to_thread(blur_jpeg, jpeg, privacy)
            crop = Crop(instance_id, jpeg, request_id, index, time.time(), faces)
            if not self.map.set_crop(crop):
                self.counters["crops_refused"] += 1
        except (EdgeError, PayloadError) as exc:
            self.counters["crops_refused"] += 1
            log.info("request %s: crop not kept for the map page: %s", request_id, exc)
        except Exception:  # the page's picture must never fail the result
            self.counters["crops_refused"] += 1
            log.exception("request %s: keeping the crop failed", request_id)

    def on_map_change(self, inst: Any, event: str) -> None:
        """Map listener (runs on the map's writer thread): announce on RC_MAP from the loop."""
        del event
        self._loop.call_soon_threadsafe(self._announce, inst)

    def _announce(self, inst: Any) -> None:
        msg = map_object_msg(inst, self.cfg.edge_id, self._seq["map"], int(time.time() * 1e6))
        self._seq["map"] += 1
        if self.viz is not None:
            self.viz.map_object(msg)
        try:
            self.bus.publish(channels.RC_MAP, msg)
        except Exception as exc:  # the map has it; RC_MAP listeners can re-read /map
            self.counters["map_announce_unsent"] += 1
            log.warning("RC_MAP for instance %s not sent: %s", inst.instance_id, exc)


def _source_name(source: int) -> str:
    return {v: k for k, v in SOURCES.items()}.get(source, "learned")
