"""The edge daemon end to end over real LCM (tcpq through the hub), a real worker process, the
public-cloud simulator over real HTTP, and the SQLite map."""

from __future__ import annotations

import asyncio
import json
import os
import signal
from dataclasses import replace
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import pytest

from edge_server.cloud.simulator.app import serve as serve_sim
from edge_server.cloud.simulator.model import LatencyModel
from edge_server.cloud.simulator.recogniser import DEFAULT_MODEL, OnnxCropRecogniser
from edge_server.cloud.simulator.state import SimConfig
from edge_server.training.primitives import primitive_views
from lcmtypes import channels, images
from lcmtypes import robocloud as rc
from lcmtypes.aio import AsyncBridge
from lcmtypes.transport import Bus
from tests.edge_server.daemon_support import (
    CLASSES,
    build_model,
    edge_config,
    get_text,
    running,
    skipped_view_msg,
    view_msg,
)

TOKEN = "crop-token"


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_model(tmp_path_factory.mktemp("model"))


class Robot:
    """The test's side of the bus: sends views, collects acks and results."""

    def __init__(self, url: str, name: str) -> None:
        self.bus = Bus(url)
        self.name = name
        self.acks: list[Any] = []
        self.results: list[Any] = []
        # the robot's own channels: only its own acks and results reach it
        ack_ch = channels.for_robot(channels.RC_VIEW_ACK, name)
        self.bus.subscribe(channels.exact(ack_ch), rc.view_ack_t, self._ack)
        result_ch = channels.for_robot(channels.RC_RESULT, name)
        self.bus.subscribe(channels.exact(result_ch), rc.result_t, self._result)
        self.foreign = 0
        self.bridge = AsyncBridge(self.bus)

    def _ack(self, m: Any) -> None:
        if m.header.robot_id == self.name:
            self.acks.append(m)
        else:
            self.foreign += 1

    def _result(self, m: Any) -> None:
        if m.header.robot_id == self.name:
            self.results.append(m)
        else:
            self.foreign += 1

    async def wait(self, pred: Any, timeout: float = 60.0) -> None:
        for _ in range(int(timeout / 0.05)):
            if pred():
                return
            await asyncio.sleep(0.05)
        raise AssertionError("timed out waiting")


async def _sim(latency_s: float) -> Any:
    cfg = SimConfig(port=0, latency=LatencyModel(fixed_s=latency_s))
    return serve_sim(cfg, OnnxCropRecogniser(DEFAULT_MODEL))


def test_four_views_one_result_on_the_map(tmp_path: Path, model_dir: Path, hub_url: str) -> None:
    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            cfg = edge_config(tmp_path, model_dir, hub_url, sim_url)
            token_file = tmp_path / "token"
            token_file.write_text(TOKEN)
            http_cfg = replace(
                cfg.http, token_env="ROBOCLOUD_TEST_UNSET", token_file=str(token_file)
            )
            cfg = replace(cfg, http=http_cfg)
            async with running(cfg) as port:
                robot = Robot(hub_url, "r1")
                robot.bridge.start()
                await asyncio.sleep(0.3)
                views = primitive_views("box", 4, n_points=600, seed=5)
                for i, pts in enumerate(views):
                    robot.bus.publish(channels.RC_VIEW, view_msg("r1", "q1", i, 4, pts))
                await robot.wait(lambda: len(robot.results) == 1)
                assert sorted(a.view_index for a in robot.acks) == [0, 1, 2, 3]
                assert {a.status for a in robot.acks} == {rc.view_ack_t.STATUS_OK}
                res = robot.results[0]
                assert res.request_id == "q1" and res.error_code == rc.result_t.ERROR_NONE
                assert res.views_received == 4 and res.winning_view in range(4)
                assert res.mission_label in CLASSES
                assert res.source in (rc.result_t.SOURCE_MISSION, rc.result_t.SOURCE_PUBLIC,
                                      rc.result_t.SOURCE_UNKNOWN)  # fmt: skip
                assert "total" in res.stage_names
                # a re-send after the answer is a duplicate, and no second result comes
                robot.bus.publish(channels.RC_VIEW, view_msg("r1", "q1", 0, 4, views[0]))
                await robot.wait(lambda: len(robot.acks) == 5)
                assert robot.acks[-1].status == rc.view_ack_t.STATUS_DUPLICATE
                body = json.loads(await get_text(port, "/map"))
                metrics = await get_text(port, "/metrics")
                assert "robocloud_views_total" in metrics
                objects = [o for f in body.get("frames", [body]) for o in f.get("objects", [])]
                assert len(objects) == 1
                assert objects[0]["n_observations"] == 4  # one observation per view
                # the winning view's crop is kept for the map page, behind the bearer token
                oid = objects[0]["id"]
                detail = json.loads(await get_text(port, f"/map/objects/{oid}"))
                assert detail["crop"]["request_id"] == "q1"
                assert detail["crop"]["view_index"] == res.winning_view
                url = f"http://127.0.0.1:{port}/map/objects/{oid}/crop"
                async with aiohttp.ClientSession() as http:
                    async with http.get(url) as r:
                        assert r.status == 401
                    auth = {"Authorization": f"Bearer {TOKEN}"}
                    async with http.get(url, headers=auth) as r:
                        assert r.status == 200 and r.content_type == "image/jpeg"
                        got = await r.read()
                sent = images.jpeg_body(view_msg("r1", "q1", res.winning_view, 4, views[0]).crop)
                assert got == sent
                # the public-cloud I/O child dies: /healthz says degraded until a new one is up
                health = json.loads(await get_text(port, "/healthz"))
                assert health["state"] == "ready", health
                (child,) = health["cloud_io"].values()
                assert child["state"] == "ready" and child["respawns"] == 0
                os.kill(child["pid"], signal.SIGKILL)
                states = []
                for _ in range(400):
                    health = json.loads(await get_text(port, "/healthz"))
                    states.append(health["state"])
                    if health["state"] == "ready" and states.count("degraded"):
                        break
                    await asyncio.sleep(0.05)
                (child,) = health["cloud_io"].values()
                assert "degraded" in states and health["state"] == "ready", states[-5:]
                assert child["respawns"] == 1
                robot.bridge.stop()

    asyncio.run(scenario())


def test_bad_payload_and_back_pressure(tmp_path: Path, model_dir: Path, hub_url: str) -> None:
    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            cfg = edge_config(tmp_path, model_dir, hub_url, sim_url, queue_size=1)
            async with running(cfg):
                robot = Robot(hub_url, "r2")
                robot.bridge.start()
                await asyncio.sleep(0.3)
                bad = view_msg("r2", "bad", 0, 1, primitive_views("box", 1, seed=1)[0])
                bad.cloud = b"RCOC garbage"
                bad.cloud_size = len(bad.cloud)
                robot.bus.publish(channels.RC_VIEW, bad)
                await robot.wait(lambda: any(r.request_id == "bad" for r in robot.results))
                assert robot.acks[0].status == rc.view_ack_t.STATUS_BAD_PAYLOAD
                res = next(r for r in robot.results if r.request_id == "bad")
                assert res.error_code == rc.result_t.ERROR_BAD_PAYLOAD and res.label == "unknown"
                # flood: 12 one-view requests at once into a queue of 1
                clouds = primitive_views("ball", 12, n_points=2000, seed=3)
                pending = {f"f{i}": view_msg("r2", f"f{i}", 0, 1, p) for i, p in enumerate(clouds)}
                busy_seen = 0
                for _round in range(60):
                    before = len(robot.acks)
                    for m in pending.values():
                        robot.bus.publish(channels.RC_VIEW, m)
                    n = before + len(pending)
                    await robot.wait(lambda n=n: len(robot.acks) == n)
                    new = robot.acks[before:]
                    busy = {a.request_id for a in new if a.status == rc.view_ack_t.STATUS_BUSY}
                    busy_seen += len(busy)
                    pending = {k: v for k, v in pending.items() if k in busy}
                    if not pending:
                        break
                    await asyncio.sleep(0.2)
                assert not pending
                assert busy_seen > 0  # back-pressure happened ...
                await robot.wait(lambda: len(robot.results) == 13)
                # ... and yet every request got exactly one result
                assert sorted(r.request_id for r in robot.results) == sorted(
                    ["bad", *(f"f{i}" for i in range(12))]
                )
                robot.bridge.stop()

    asyncio.run(scenario())


def test_two_robots_one_edge_each_its_own_map_frame(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            cfg = edge_config(tmp_path, model_dir, hub_url, sim_url)
            async with running(cfg) as port:
                robots = [Robot(hub_url, "alpha"), Robot(hub_url, "beta")]
                for r in robots:
                    r.bridge.start()
                await asyncio.sleep(0.3)
                views = primitive_views("can", 2, n_points=600, seed=8)
                for r in robots:  # the same request id from both robots
                    for i, pts in enumerate(views):
                        r.bus.publish(channels.RC_VIEW, view_msg(r.name, "same", i, 2, pts))
                for r in robots:
                    await r.wait(lambda r=r: len(r.results) == 1)
                await asyncio.sleep(0.3)
                for r in robots:
                    assert [m.request_id for m in r.results] == ["same"]
                    assert len(r.acks) == 2
                    assert r.foreign == 0  # the other robot's acks and results never came
                body = json.loads(await get_text(port, "/map"))
                frames = {f["name"]: f["objects"] for f in body["frames"]}
                assert set(frames) == {"alpha", "beta"}
                assert [len(o) for o in frames.values()] == [1, 1]
                for r in robots:
                    r.bridge.stop()

    asyncio.run(scenario())


def test_skipped_viewpoints_do_not_make_the_edge_wait(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            # a view timeout far longer than the test's patience: only the skips can end it
            cfg = edge_config(tmp_path, model_dir, hub_url, sim_url, view_timeout_s=120.0)
            async with running(cfg):
                robot = Robot(hub_url, "r3")
                robot.bridge.start()
                await asyncio.sleep(0.3)
                views = primitive_views("box", 2, n_points=600, seed=2)
                for i, pts in enumerate(views):
                    robot.bus.publish(channels.RC_VIEW, view_msg("r3", "part", i, 4, pts))
                for i in (2, 3):
                    skip = skipped_view_msg("r3", "part", i, 4, "unreachable: bump")
                    robot.bus.publish(channels.RC_VIEW, skip)
                for i in range(2):
                    robot.bus.publish(channels.RC_VIEW, skipped_view_msg("r3", "none", i, 2, "no"))
                await robot.wait(lambda: len(robot.results) == 2, timeout=30)
                res = {r.request_id: r for r in robot.results}
                assert res["part"].error_code == rc.result_t.ERROR_NONE
                assert (res["part"].views_received, res["part"].views_expected) == (2, 4)
                assert res["none"].error_code == rc.result_t.ERROR_NO_VIEWS
                assert res["none"].label == "unknown"
                assert {a.status for a in robot.acks} == {rc.view_ack_t.STATUS_OK}
                robot.bridge.stop()

    asyncio.run(scenario())


def test_2d_path_images_in_labels_on_the_map(tmp_path: Path, model_dir: Path, hub_url: str) -> None:
    from firmware_bridge.sim.scenes import render_demo_frame
    from firmware_bridge.sim.world import load_world
    from lcmtypes import images

    sim = render_demo_frame(seed=0)
    frame, (bx, by, bth) = sim.frame, sim.base_pose
    msg = rc.image_t()
    msg.header.robot_id, msg.frame_id, msg.t_tol_ms = "r2d", 1, 2000
    msg.pose.x, msg.pose.y, msg.pose.theta = bx, by, bth
    c = msg.camera
    c.width, c.height = frame.intrinsics.width, frame.intrinsics.height
    c.fx, c.fy, c.cx, c.cy = (frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx,
                              frame.intrinsics.cy)  # fmt: skip
    c.base_from_camera = [float(v) for v in frame.mount.base_from_camera().reshape(16)]
    msg.jpeg = images.encode_jpeg(frame.color)
    msg.jpeg_size = len(msg.jpeg)
    msg.depth = images.encode_depth_png(frame.depth)
    msg.depth_size = len(msg.depth)
    truth = {o.id: o for o in load_world("demo").objects}
    visible = {i: truth[i] for i in np.unique(sim.instance_ids) if i in truth}
    root = Path(__file__).resolve().parents[2]

    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            detector = str(root / "models" / "detector")
            cfg = edge_config(
                tmp_path, model_dir, hub_url, sim_url, detector_dir=detector, psi_thr_2d=0.0
            )
            async with running(cfg) as port:
                bus = Bus(hub_url)
                await asyncio.sleep(0.3)
                bus.publish(channels.RC_IMAGE, msg)
                bad = rc.image_t.decode(msg.encode())
                bad.jpeg, bad.jpeg_size = b"RCIM-broken", 11
                bus.publish(channels.RC_IMAGE, bad)
                objects: list[Any] = []
                for _ in range(600):  # the frame's detections are stored one after another
                    body = json.loads(await get_text(port, "/map"))
                    objects = [o for f in body["frames"] for o in f["objects"]]
                    if len(objects) >= 2:
                        break
                    await asyncio.sleep(0.1)
                assert objects, "no 2D observation reached the map"
                near = 0
                for o in visible.values():
                    d = min(np.hypot(m["xyz"][0] - o.x, m["xyz"][1] - o.y) for m in objects)
                    near += d < 0.3
                assert near >= 2, (objects, [(o.label, o.x, o.y) for o in visible.values()])

    asyncio.run(scenario())
