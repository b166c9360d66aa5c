"""Two edges for one site: the agent's link fails over when its edge is killed mid-mission.

Each edge daemon is its own LCM endpoint (its own tcpq hub, processes on loopback); both keep the
site's one map in the same SQLite file (one host). The agent's own link (`agent.link.EdgeLink`,
with edge A's URL and B's as `link.failover_urls`) replays the views a demo mission recorded
(bench/data/fleet_views.lcmlog: 8 objects, 4 views each — the agent's segmentation and codec,
without the emulated robot, whose pty link fails under load). In the middle of the third object
(two views acknowledged by A) A is killed with SIGKILL: the link hears no heartbeat, fails over
to B and re-sends the open request's views there. Every object is answered (the first two by A,
the rest by B), and the site map read through B holds every view once: nothing lost, nothing
stored twice.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import lcm

from agent.config import LinkConfig
from agent.link import ACKED, DUPLICATE, EdgeLink
from agent.messages import Stamper
from lcmtypes import robocloud as rc
from lcmtypes.transport import Bus, HubProcess, ensure_hub
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[2]
WORLD = ROOT / "tests" / "agent" / "data" / "two_objects.toml"
FIXTURE = ROOT / "bench" / "data" / "fleet_views.lcmlog"


def edge_toml(name: str, url: str, tmp: Path, site_db: Path) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = tmp / "edge.toml"
    cfg.write_text(
        f"""edge_id = "{name}"
[link]
lcm_url = "{url}"
start_hub = false
[http]
port = 0
port_file = "{tmp / "port"}"
[work]
model_dir = "{ROOT / "models" / "recognition"}"
workers = 1
view_timeout_s = 30.0
[map]
db_path = "{site_db}"
[learn]
enabled = false
[cloud.gate]
psi_thr = 0.0
[cloud.latency]
db_path = ""
"""
    )
    return cfg


def start(cfg: Path, tmp: Path) -> tuple[subprocess.Popen[bytes], int]:
    """The edge daemon as a subprocess; its HTTP port once it has written it."""
    log = (tmp / "edge.log").open("ab")
    proc = subprocess.Popen([sys.executable, "-m", "edge_server.daemon", "--config", str(cfg)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log)  # fmt: skip
    log.close()
    port = tmp / "port"
    for _ in range(1200):
        text = port.read_text().strip() if port.exists() else ""
        if text:
            return proc, int(text)
        assert proc.poll() is None, (tmp / "edge.log").read_text()[-3000:]
        time.sleep(0.05)
    raise AssertionError("edge daemon did not start")


def site_map(port: int) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/map", timeout=10) as r:
        body: dict[str, Any] = json.loads(r.read())
    return {f["name"]: f["objects"] for f in body["frames"]}


def recorded_objects() -> list[list[Any]]:
    by_request: dict[str, list[Any]] = {}
    for ev in lcm.EventLog(str(FIXTURE), "r"):
        v = rc.view_t.decode(ev.data)
        v.t_tol_ms = 0  # the edge alone: never the public cloud
        by_request.setdefault(str(v.request_id), []).append(v)
    return [sorted(vs, key=lambda v: int(v.view_index)) for vs in by_request.values()]


def test_edge_killed_mid_mission_the_other_edge_answers_every_object(
    tmp_path: Path, hub_url: str
) -> None:
    objects = recorded_objects()
    assert len(objects) == 8 and all(len(vs) == 4 for vs in objects)
    site_db = tmp_path / "site.sqlite"
    url_b = f"tcpq://127.0.0.1:{free_port()}"
    results: dict[str, Any] = {}
    with ExitStack() as stack:
        hub_b = ensure_hub(url_b)
        assert isinstance(hub_b, HubProcess)
        stack.callback(hub_b.stop)
        dir_a, dir_b = tmp_path / "a", tmp_path / "b"
        edge_a, _port_a = start(edge_toml("edge-a", hub_url, dir_a, site_db), dir_a)
        stack.callback(lambda: edge_a.poll() is None and edge_a.kill())
        edge_b, port_b = start(edge_toml("edge-b", url_b, dir_b, site_db), dir_b)
        stack.callback(lambda: (edge_b.send_signal(signal.SIGTERM), edge_b.wait(timeout=30)))
        cfg = LinkConfig(ack_timeout_s=1.0, result_timeout_s=60.0, failover_urls=(url_b,),
                         failover_after_s=2.0)  # fmt: skip
        bus = Bus(hub_url, role="agent")
        stack.callback(bus.close)
        link = EdgeLink(bus, Stamper("alpha"), cfg, failover=cfg.failover_urls)
        stack.callback(lambda: [b.close() for b in link.buses[1:] if b is not None])
        link.pump(1.0)  # edge A's first heartbeats
        for k, views in enumerate(objects):
            request = f"alpha-site-{k}"
            link.open_request(request)
            for j, view in enumerate(views):
                if (k, j) == (2, 2):  # A acknowledged views 0 and 1 of this object: kill it
                    os.kill(edge_a.pid, signal.SIGKILL)
                    edge_a.wait(timeout=30)
                view.request_id = request
                out = link.send_view(view)
                assert out.status in (ACKED, DUPLICATE), (request, j, out)
            res = link.await_result(request)
            assert res is not None, f"{request}: no result"
            results[request] = res
            link.close_request(request)
        link.pump(2.0)  # a late second answer would be counted, not taken
        frames = site_map(port_b)
    senders = [results[f"alpha-site-{k}"].header.sender_id for k in range(len(objects))]
    assert senders[:2] == ["edge-a", "edge-a"] and set(senders[2:]) == {"edge-b"}, senders
    assert all(r.error_code == rc.result_t.ERROR_NONE for r in results.values())
    assert all(r.views_received == 4 for r in results.values())  # the re-sent views arrived
    assert link.counters["failovers"] == 1 and link.counters["failover_resends"] >= 2
    # one site map, through B: every object's views once (A's two objects and B's six)
    objs = frames["alpha"]
    assert sum(o["n_observations"] for o in objs) == 4 * len(objects), objs
    assert {r.request_id for r in results.values()} == {f"alpha-site-{k}" for k in range(8)}
