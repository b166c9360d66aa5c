"""Rerun recordings (issue 21): the daemon records a real run live ([viz] rerun_path), lcm-logger
records the same traffic, `robocloud replay` turns that log into a second recording; both are read
back with Rerun's own reader (rerun.chunk.RrdReader) and must hold the expected entities."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import subprocess
import time
import urllib.request
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import cv2
import lcm
import numpy as np
import pytest
from rerun.chunk import RrdReader

from edge_server.cli import main as cli_main
from edge_server.daemon.config import VizConfig
from edge_server.errors import VizError
from edge_server.map.localisation import Pose2D
from edge_server.training.primitives import primitive_views
from edge_server.viz.replay import replay_log
from edge_server.viz.rerun_log import Recorder
from edge_server.viz.serve import serve_web
from lcmtypes import channels, spy
from lcmtypes import robocloud as rc
from tests.edge_server.daemon_support import build_model, edge_config, running, view_msg
from tests.edge_server.test_daemon_service import Robot, _sim

REQUESTS = {"q1": 0.0, "q2": 3.0}  # request -> robot x: two objects 3 m apart


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_model(tmp_path_factory.mktemp("model"))


def entities(path: Path) -> dict[str, dict[str, list[Any]]]:
    """entity path -> component column -> every logged row (Rerun's reader, all chunks)."""
    out: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name or name in ("source", "label", "confidence", "n_observations"):
                out[chunk.entity_path][name].extend(batch.column(name).to_pylist())
    return out


def scan_msg(robot: str, x: float) -> Any:
    s = rc.scan_t()
    s.header.robot_id = robot
    s.pose.x, s.pose.y, s.pose.theta = x, 0.0, 0.0
    s.angle_min, s.angle_increment, s.range_min, s.range_max = -0.5, 0.02, 0.1, 4.0
    s.ranges = [2.0] * 50
    s.n_ranges = len(s.ranges)
    s.heights = s.extents = [0.0] * 50
    return s


def pose_msg(robot: str, x: float) -> Any:
    p = rc.pose_t()
    p.header.robot_id, p.frame = robot, "odom"
    p.pose.x, p.pose.y, p.pose.theta = x, 0.1 * x, 0.0
    return p


def test_live_recording_and_replay_of_the_same_run(
    tmp_path: Path, model_dir: Path, hub_url: str
) -> None:
    live, log_path, replayed = tmp_path / "live.rrd", tmp_path / "run.lcmlog", tmp_path / "r.rrd"
    logger = subprocess.Popen(
        [str(spy.lcm_bin("lcm-logger")), f"--lcm-url={hub_url}", "-q", "-f", str(log_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )

    async def scenario() -> None:
        async with await _sim(0.05) as (_app, sim_url):
            cfg = edge_config(tmp_path, model_dir, hub_url, sim_url)
            cfg = replace(cfg, viz=VizConfig(rerun_path=str(live), grid_every_s=0.0))
            async with running(cfg):
                robot = Robot(hub_url, "r1")
                robot.bridge.start()
                await asyncio.sleep(0.5)
                for n, (req, x) in enumerate(REQUESTS.items()):
                    for k in range(3):
                        robot.bus.publish(channels.RC_POSE, pose_msg("r1", x + 0.2 * k))
                    robot.bus.publish(channels.RC_SCAN, scan_msg("r1", x))
                    views = primitive_views("box", 4, n_points=500, seed=n)
                    for i, pts in enumerate(views):
                        v = view_msg("r1", req, i, 4, pts)
                        v.pose.x = x
                        robot.bus.publish(channels.RC_VIEW, v)
                    await robot.wait(lambda n=n: len(robot.results) == n + 1)
                robot.bus.publish_raw(channels.RC_VIEW, b"\x00" * 8 + b"not a view")
                await asyncio.sleep(0.5)  # RC_MAP of the last object reaches the logger

    try:
        time.sleep(1.0)  # the logger subscribed at the hub
        asyncio.run(scenario())
    finally:
        logger.send_signal(signal.SIGTERM)
        logger.wait(timeout=10)

    for path, is_live in ((live, True), (None, False)):
        if path is None:
            counts = replay_log(log_path, replayed)
            assert counts["views"] == 8 and counts["results"] == 2, counts
            assert counts["undecodable"] == 1, counts  # the garbage RC_VIEW: counted, skipped
            path = replayed
        ents = entities(path)
        clouds = [e for e in ents if e.startswith("/world/r1/views/")]
        assert sorted(clouds) == sorted(
            f"/world/r1/views/{r}/view_{i}" for r in REQUESTS for i in range(4)
        )
        for e in clouds:  # in the map frame: in front of the robot that took it (x = 0 or 3)
            (pts,) = ents[e]["Points3D:positions"][:1]
            xs = np.array(pts)[:, 0]
            want = REQUESTS[e.split("/")[4]]
            assert 0.3 < float(np.median(xs)) - want < 3.0, (e, np.median(xs))
        crops = [e for e in ents if e.startswith("/crops/r1/")]
        assert len(crops) == 8
        assert all(ents[e]["EncodedImage:blob"] for e in crops)
        # the latest crop: one size always, so the viewer does not take it for a video
        latest = ents["/latest_crop/r1"]["EncodedImage:blob"]
        assert len(latest) == 8
        shapes = {cv2.imdecode(np.frombuffer(bytes(b[0]), np.uint8), 1).shape for b in latest}
        assert shapes == {(256, 256, 3)}
        objects = [e for e in ents if e.startswith("/world/map/r1/objects/")]
        assert len(objects) == 2  # one per object, with its label and source
        for e in objects:
            (labels,) = ents[e]["Points3D:labels"][-1:]
            assert len(labels) == 1 and "obs)" in labels[0]
            assert ents[e]["source"][-1] and ents[e]["label"][-1]
        results = [t for (t,) in ents["/log/r1/results"]["TextLog:text"]]
        assert sorted(t.split(":")[0] for t in results) == ["q1", "q2"]
        assert all("box (mission, confidence 1.000)" in t for t in results), results
        (strip,) = ents["/world/r1/path"]["LineStrips3D:strips"][-1]
        assert len(strip) >= 4  # RC_POSE at x = 0, 0.2, 0.4, then 3.0, ...
        assert ents["/world/map/r1/grid"]["Mesh3D:albedo_texture_buffer"]
        assert ents["/grid/r1"]["Image:buffer"]
        view_lines = [t for (t,) in ents["/log/r1/views"]["TextLog:text"]]
        if is_live:  # each view's own answer and the gate's route exist only live
            assert sorted(t.split(":")[0] for t in view_lines) == [
                f"{r} view {i}" for r in REQUESTS for i in range(4)
            ]
            assert all("route keep_confident" in t for t in results)  # Ψ 1.0 >= Ψthr 1.0
        else:  # the interim answers after views 0..2 of each request
            assert len(view_lines) == 6 and all(" after view " in t for t in view_lines)
            assert all("route not recorded" in t for t in results)


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["replay", str(tmp_path / "missing.lcmlog")]) == 1
    assert "no LCM log" in capsys.readouterr().err
    junk = tmp_path / "junk.lcmlog"
    junk.write_bytes(b"this is not an LCM log" * 10)
    assert cli_main(["replay", str(junk), "--out", str(tmp_path / "j.rrd")]) in (0, 1)
    (tmp_path / "file").write_text("")
    with pytest.raises(VizError):
        Recorder(tmp_path / "file" / "x.rrd")
    # a bad pose or a broken message is logged and counted, never raised
    rec = Recorder(tmp_path / "ok.rrd")
    rec.pose("r", Pose2D(float("nan"), 0.0, 0.0))
    rec.result(object())  # not a result_t
    assert rec.errors == 1
    rec.close()
    rec.close()


def test_replay_cli_writes_next_to_the_log(tmp_path: Path) -> None:
    log_path = tmp_path / "small.lcmlog"
    ev = lcm.EventLog(str(log_path), "w", overwrite=True)
    for k in range(3):
        ev.write_event(int(1e6 * (1 + k)), channels.RC_POSE, pose_msg("r9", 0.5 * k).encode())
    ev.write_event(int(5e6), channels.RC_SCAN, scan_msg("r9", 1.0).encode())
    ev.close()
    assert cli_main(["replay", str(log_path)]) == 0
    ents = entities(log_path.with_suffix(".rrd"))
    assert "/world/r9/path" in ents and "/grid/r9" in ents


def _listening(port: int) -> set[str]:
    """Local addresses (hex, /proc/net/tcp*) of sockets listening on `port`."""
    out = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(OSError), open(name) as f:
            for line in f.read().splitlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, hexport = local.rsplit(":", 1)
                if state == "0A" and int(hexport, 16) == port:
                    out.add(addr)
    return out


def test_web_viewer_is_served_on_loopback_only(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "s.rrd")
    rec.pose("r", Pose2D(0.0, 0.0, 0.0))
    rec.close()
    with serve_web(tmp_path / "s.rrd") as url:
        web = int(url.split("/")[2].split(":")[1])
        grpc = int(unquote(url).split("127.0.0.1:")[2].split("/")[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=30) as resp:
            assert b"re_viewer" in resp.read()  # the wheel's web viewer
        for port in (web, grpc):
            assert _listening(port) == {"0100007F"}, (port, _listening(port))
    with pytest.raises(VizError), serve_web(tmp_path / "missing.rrd"):
        pass


def test_latest_crop_canvas_has_one_size() -> None:
    from edge_server.viz.rerun_log import fixed_canvas

    shapes = set()
    for h, w in ((64, 64), (30, 200), (400, 90), (1, 1)):
        img = np.full((h, w, 3), (0, 0, 255), np.uint8)
        out = fixed_canvas(bytes(cv2.imencode(".jpg", img)[1]))
        dec = cv2.imdecode(np.frombuffer(out, np.uint8), 1)
        shapes.add(dec.shape)
        assert dec[128, 128, 2] > 200  # the crop is on it, centred
    assert shapes == {(256, 256, 3)}
    assert fixed_canvas(b"not a jpeg") == b""
