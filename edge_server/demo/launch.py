"""The demo's launcher: start every part as its own process, run one mission, score the map.

    python -m edge_server.demo              # run the mission, print the table, write out/, exit
    python -m edge_server.demo --serve      # ... then leave the daemons running (web page)

Processes: LCM hub, lcm-logger (every message of the mission into out/demo.lcmlog), public-cloud
simulator, emulated robot, edge daemon, agent daemon. All listen on loopback only; LCM goes over
tcpq:// through the hub (no multicast on the host).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

from edge_server.demo import configs
from edge_server.demo.score import score, summary_json, table
from lcmtypes import channels, spy
from lcmtypes import robocloud as rc
from lcmtypes.transport import Bus, ensure_hub

ROOT = Path(__file__).resolve().parents[2]
SOURCES = {0: "mission", 1: "public", 2: "unknown", 3: "learned"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Procs:
    """Child processes, stopped in reverse order (SIGTERM, then SIGKILL after a grace period)."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.children: list[tuple[str, subprocess.Popen[str]]] = []

    def start(
        self, name: str, args: list[str], stdout: bool = False, stderr_only: bool = False
    ) -> subprocess.Popen[str]:
        """stderr_only: the child writes (and rotates) its own out/<name>.log; its stderr
        (warnings, tracebacks) goes to out/<name>.stderr."""
        log = open(self.logs / f"{name}.{'stderr' if stderr_only else 'log'}", "w")  # noqa: SIM115 - the child writes it
        proc = subprocess.Popen(
            args, cwd=ROOT, text=True, stderr=log,
            stdout=subprocess.PIPE if stdout else log,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )  # fmt: skip
        self.children.append((name, proc))
        return proc

    def stop(self) -> None:
        for _name, proc in reversed(self.children):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for _name, proc in reversed(self.children):
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def wait_file(path: Path, proc: subprocess.Popen[str], what: str, timeout_s: float = 120) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.stat().st_size > 0:
            return path.read_text()
        if proc.poll() is not None:
            raise SystemExit(f"demo: {what} exited with {proc.returncode}; see its log")
        time.sleep(0.1)
    raise SystemExit(f"demo: {what} did not start within {timeout_s} s")


class Watch:
    """The demo's own bus client: results and views for the table, status lines for progress."""

    def __init__(self, url: str) -> None:
        self.bus = Bus(url)
        self.results: list[dict[str, Any]] = []
        self.views = 0
        self.bus.subscribe(channels.any_robot(channels.RC_RESULT), rc.result_t, self.on_result)
        self.bus.subscribe(channels.RC_VIEW, rc.view_t, self.on_view)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.bus.handle(0.2)

    def on_view(self, v: Any) -> None:
        if v.attempt == 0:
            self.views += 1

    def on_result(self, r: Any) -> None:
        stages = dict(zip(r.stage_names, r.stage_ms, strict=False))
        row = {
            "request_id": r.request_id, "label": r.label, "source": SOURCES.get(r.source, "?"),
            "mission_label": r.mission_label, "xyz": list(r.object_xyz),
            # the edge's own time on the object: recognition + gate + public cloud (the robot's
            # driving between viewpoints is not latency of the recogniser)
            "latency_ms": float(sum(stages.get(k, 0.0) for k in ("recognise", "gate", "public"))),
            "views": int(r.views_received),
            "public_called": stages.get("public", 0.0) > 0.0,
        }  # fmt: skip
        self.results.append(row)
        print(
            f"  result {len(self.results):>2}: {r.label:<12} ({row['source']}, mission said "
            f"{r.mission_label or '-'}; {row['views']} views, {row['latency_ms']:.0f} ms)",
            flush=True,
        )

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2)


def fetch(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=30) as r:
        return bytes(r.read())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m edge_server.demo", description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("out"))
    ap.add_argument("--world", default="demo", help="world name or .toml/.json file")
    ap.add_argument(
        "--generate",
        type=int,
        default=None,
        metavar="SEED",
        help="a generated room (firmware_bridge.sim.generate; written to OUT/world-SEED.toml) "
        "instead of --world; it has no survey spots, so the agent explores",
    )
    ap.add_argument("--record", action="store_true",
                    help="the agent records its mission's LCM traffic into OUT/agent.lcmlog "
                    "([agent] record_lcm; robocloud label)")  # fmt: skip
    ap.add_argument("--time-scale", type=float, default=4.0, help="emulated s per wall s")
    ap.add_argument(
        "--cloud-scale",
        type=float,
        default=0.05,
        help="public-cloud latency scale (0.05: CloudSight's 12.3 s mean -> 0.6 s)",
    )
    ap.add_argument("--t-tol-ms", type=int, default=3000)
    ap.add_argument(
        "--variant",
        choices=sorted(configs.VARIANTS),
        default="",
        help="issue 18's mission variant (default: the agent's own defaults)",
    )
    ap.add_argument(
        "--explore",
        choices=("auto", "on", "off"),
        default="auto",
        help="frontier exploration: auto = when the world has no survey spots",
    )
    ap.add_argument(
        "--explore-budget-s", type=float, default=900.0, help="robot seconds for exploring"
    )
    ap.add_argument("--model-dir", type=Path, default=ROOT / "models" / "recognition")
    ap.add_argument("--timeout-s", type=float, default=900.0)
    ap.add_argument("--serve", action="store_true", help="leave the daemons running afterwards")
    args = ap.parse_args(argv)
    out: Path = args.out.resolve()
    if Path(args.world).is_file():  # the children run in the project root
        args.world = str(Path(args.world).resolve())
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("edge-map.sqlite", "edge-map.sqlite-wal", "edge-map.sqlite-shm", "edge.port",
                  "robot.json", "cloud-latency.sqlite", "camera.sock"):  # fmt: skip
        (out / stale).unlink(missing_ok=True)
    py = sys.executable
    world = args.world
    if args.generate is not None:
        from firmware_bridge.sim.generate import write_world  # lazy: the demo's offline side

        world = str(write_world(args.generate, out / f"world-{args.generate}.toml"))
    url = f"tcpq://127.0.0.1:{free_port()}"
    procs = Procs(out)
    hub = ensure_hub(url)
    t0 = time.monotonic()
    finished = False
    try:
        print(f"demo: LCM hub on {url}", flush=True)
        # LCM's own logger (the real binary, not the pip wrapper: SIGTERM closes the log cleanly);
        # started first and stopped last, so it holds the whole mission
        procs.start("lcm-logger", [str(spy.lcm_bin("lcm-logger")), f"--lcm-url={url}", "-f",
                                   "-q", str(out / "demo.lcmlog")])  # fmt: skip
        sim = procs.start("cloud-sim", [py, "-m", "edge_server.cloud.simulator", "--port", "0",
                                        "--scale", str(args.cloud_scale)], stdout=True)  # fmt: skip
        assert sim.stdout is not None
        line = sim.stdout.readline().strip()
        if not line.startswith("listening "):
            raise SystemExit(f"demo: cloud simulator did not start: {line!r}")
        cloud_url = line.split()[1]
        print(f"demo: public-cloud simulator on {cloud_url}", flush=True)
        robot = procs.start("robot", [
            py, "-m", "firmware_bridge.sim.robot", "--world", world,
            "--camera", f"unix:{out / 'camera.sock'}", "--time-scale", str(args.time_scale),
            "--ready-file", str(out / "robot.json"), "--truth", str(out / "truth.json"),
        ])  # fmt: skip
        ready = json.loads(wait_file(out / "robot.json", robot, "emulated robot"))
        truth = json.loads((out / "truth.json").read_text())
        print(f"demo: emulated robot on {ready['serial']}, camera {ready['camera']}, "
              f"world {ready['world']} ({len(truth['objects'])} objects), "
              f"time x{args.time_scale}", flush=True)  # fmt: skip
        t_est = 12810.0 * args.cloud_scale
        (out / "edge.toml").write_text(
            configs.edge_toml(out, url, cloud_url, args.model_dir.resolve(), t_est)
        )
        edge = procs.start(
            "edge",
            [py, "-m", "edge_server.daemon", "--config", str(out / "edge.toml")],
            stderr_only=True,
        )
        port = int(wait_file(out / "edge.port", edge, "edge daemon"))
        page = f"http://127.0.0.1:{port}/"
        print(f"demo: edge daemon ready, live map at {page}", flush=True)
        watch = Watch(url)
        explore = args.explore == "on" or (args.explore == "auto" and not truth["survey_points_m"])
        (out / "agent.toml").write_text(configs.agent_toml(
            url, ready["serial"], ready["camera"], args.time_scale, truth["start_pose"],
            truth["survey_points_m"], args.t_tol_ms, log_file=str(out / "agent.log"),
            explore=explore, explore_budget_s=args.explore_budget_s, variant=args.variant,
            record_lcm=str(out / "agent.lcmlog") if args.record else "",
        ))  # fmt: skip
        agent = procs.start("agent", [py, "-m", "agent.daemon", "--config",
                                      str(out / "agent.toml"), "--once"],
                            stderr_only=True)  # fmt: skip
        print(
            "demo: agent started: "
            + ("survey and explore" if explore else "survey")
            + ", then the views of every object found"
            + (f" (variant {args.variant})" if args.variant else ""),
            flush=True,
        )
        try:
            code = agent.wait(timeout=args.timeout_s)
        except subprocess.TimeoutExpired:
            agent.send_signal(signal.SIGTERM)
            code = agent.wait(timeout=30)
            print(f"demo: mission did not finish within {args.timeout_s} s", flush=True)
        time.sleep(1.0)
        watch.stop()
        mission_s = time.monotonic() - t0
        body = json.loads(fetch(page + "map"))
        (out / "map.json").write_text(json.dumps(body, indent=1))
        (out / "map.png").write_bytes(fetch(page + "map.png"))
        objects = [o for f in body.get("frames", []) for o in f.get("objects", [])]
        card = json.loads((args.model_dir / "model_card.json").read_text())
        rows, summary = score(truth, objects, watch.results, known_labels=card["classes"])
        print()
        print(table(rows))
        print()
        print(f"accuracy with the public cloud: {summary['accuracy_with_cloud']:.0%}   "
              f"mission cloud only: {summary['accuracy_mission_only']:.0%}   "
              f"({len(watch.results)} results, {watch.views} views, {mission_s:.0f} s, "
              f"agent exit {code})")  # fmt: skip
        doc = summary_json(rows, summary) | {"mission_s": round(mission_s, 1), "agent_exit": code}
        doc |= {
            "variant": args.variant,
            "explore": explore,
            "time_scale": args.time_scale,
            "world": ready["world"],
            "results": watch.results,
            "map_objects": [
                {k: o.get(k) for k in ("label", "source", "xyz", "n_observations")} for o in objects
            ],
            "agent_mission": agent_mission_summary(out / "agent.log"),
            "bumps": bumps(out / "robot.log"),
        }
        (out / "summary.json").write_text(json.dumps(doc, indent=1))
        print(f"wrote {out / 'map.png'}, {out / 'map.json'}, {out / 'summary.json'}")
        finished = True
        if args.serve:
            print(f"daemons left running: live map at {page} (Ctrl-C to stop)", flush=True)
            stop = threading.Event()
            signal.signal(signal.SIGINT, lambda *_: stop.set())
            signal.signal(signal.SIGTERM, lambda *_: stop.set())
            stop.wait()
        return 0 if code == 0 else 1
    finally:
        procs.stop()
        if hub is not None:
            hub.stop()
        if finished:
            write_exports(out)


def agent_mission_summary(log: Path) -> dict[str, Any]:
    """The agent's last "mission summary: {json}" log line (robot seconds per phase, views,
    counters); {} when there is none."""
    found: dict[str, Any] = {}
    if log.exists():
        for line in log.read_text(errors="replace").splitlines():
            _, sep, rest = line.partition("mission summary: ")
            if sep:
                try:
                    found = json.loads(rest)
                except json.JSONDecodeError:
                    continue
    return found


def bumps(log: Path) -> int:
    """Times the emulated bumper was pressed by touching the world (the robot's log)."""
    if not log.exists():
        return 0
    return sum(
        "emulated robot: bumper" in line for line in log.read_text(errors="replace").splitlines()
    )


def write_exports(out: Path) -> None:
    """After the edge stopped (its grids saved): the maps other software loads, from its store;
    the LCM log is complete now that lcm-logger stopped."""
    from edge_server.errors import EdgeError
    from edge_server.map.export import export_map
    from edge_server.map.service import MapService

    try:
        svc = MapService(out / "edge-map.sqlite")
        try:
            paths = export_map(svc, out)
        finally:
            svc.close()
    except EdgeError as e:
        print(f"demo: map export failed: {e}", flush=True)
        return
    log = out / "demo.lcmlog"
    size = f" ({log.stat().st_size / 1e6:.1f} MB)" if log.exists() else " (missing)"
    print(f"wrote {', '.join(str(p) for p in paths)}, {log}{size}", flush=True)
