"""`robocloud-agent --config agent.toml`: the on-robot daemon (a systemd Type=notify service).

Threads: the mission runs in a worker thread; the main thread is the supervisor. It sends
READY=1 once the base, camera and bus are up, then every `link.heartbeat_s` publishes status_t
and pose_t and pings the systemd watchdog (WATCHDOG=1) as long as the mission is making progress
(see `agent.stall_s`). SIGTERM/SIGINT stop the wheels first (the driver's stop() aborts a running
primitive), then the mission, then publish STOPPING and close everything. Logs go to stderr
(the journal). Exit codes: 0 clean stop or finished mission, 1 runtime failure (no base, camera
or bus; lost link), 2 bad configuration (the message names the field).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections import Counter
from types import FrameType

from agent.config import AgentConfig, load_config
from agent.devices import open_base, open_camera
from agent.errors import AgentError, ConfigError, MissionAborted
from agent.guard import start_guard
from agent.link import EdgeLink
from agent.messages import Stamper, pose_msg, status_msg
from agent.mission import Mission, MissionReport, MobileBase
from firmware_bridge.camera.base import DepthCamera
from firmware_bridge.errors import FirmwareBridgeError
from lcmtypes import channels
from lcmtypes.errors import TransportError, WireError
from lcmtypes.logs import setup_logging
from lcmtypes.robocloud import status_t
from lcmtypes.systemd import sd_notify, watchdog_interval_s
from lcmtypes.transport import Bus, ensure_hub

log = logging.getLogger("agent")


def _summary(rep: MissionReport) -> str:
    parts = []
    for o in rep.objects:
        sent = sum(v.status == "sent" for v in o.views)
        skipped = [f"{v.index}:{v.status}" for v in o.views if v.status != "sent"]
        parts.append(
            f"object {o.object_id} {o.label or o.result} ({sent}/{len(o.views)} views"
            + (f", skipped {' '.join(skipped)}" if skipped else "")
            + ")"
        )
    return f"{rep.candidates} candidates; " + "; ".join(parts)


class Daemon:
    """Supervisor of one mission run; devices and bus are injected (the composition root is
    `run_daemon`)."""

    def __init__(
        self, cfg: AgentConfig, base: MobileBase, camera: DepthCamera, bus: Bus, *, once: bool
    ) -> None:
        self.cfg = cfg
        self.base = base
        self.camera = camera
        self.bus = bus
        self.once = once
        self.stamper = Stamper(cfg.agent.robot_id)
        self.lock = threading.Lock()
        self.link = EdgeLink(
            bus, self.stamper, cfg.link, lock=self.lock, failover=cfg.link.failover_urls
        )
        self.mission = Mission(cfg, base, camera, self.link, self.stamper)
        self.link.on_wait = self._kick
        self.stop = threading.Event()
        self.exit_code = 0
        self.reports: list[MissionReport] = []
        self.last_summary = "none"
        self.started = time.monotonic()
        self._worker = threading.Thread(target=self._mission_loop, name="mission", daemon=True)

    def _kick(self) -> None:
        """Called from the link's waits: liveness, and a stop request ends a wait at once
        (MissionAborted) instead of after the ack / result bound."""
        self.mission.progress()

    def _mission_loop(self) -> None:
        try:
            while not self.stop.is_set():
                rep = self.mission.run()
                self.reports.append(rep)
                summary = _summary(rep)
                log.info("mission done: %s", summary)
                self.last_summary = summary[:400]
                if not self.cfg.agent.repeat:
                    break
        except MissionAborted:
            log.info("mission aborted")
        except (FirmwareBridgeError, WireError, AgentError) as exc:
            log.error("mission failed: %s: %s", type(exc).__name__, exc)
            self.exit_code = 1
        except Exception:
            log.exception("mission crashed")
            self.exit_code = 1
        finally:
            self.mission.state = f"idle; last mission: {self.last_summary}"

    def request_stop(self, why: str) -> None:
        """Wheels first, then the mission. Safe from a signal handler or another thread."""
        if self.stop.is_set():
            return
        log.info("stopping (%s): wheels first", why)
        try:
            self.base.stop()
        except Exception as exc:  # the stop must go on whatever the base says
            log.error("base stop failed: %s", exc)
        self.stop.set()
        self.mission.stopping.set()

    def counters(self) -> Counter[str]:
        c: Counter[str] = Counter(self.mission.counters)
        c.update({f"link_{k}": v for k, v in self.link.counters.items()})
        c.update({f"rejected_{k}": v for k, v in self.bus.rejected.items()})
        return c

    def heartbeat(self, state: int) -> None:
        uptime = time.monotonic() - self.started
        msg = status_msg(
            self.stamper.header(channels.RC_STATUS),
            state,
            uptime,
            self.mission.state,
            self.counters(),
        )
        try:
            self.link.publish(channels.RC_STATUS, msg)
            self.link.publish(
                channels.RC_POSE, pose_msg(self.stamper.header(channels.RC_POSE), self.base.pose())
            )
        except Exception as exc:  # a heartbeat must never kill the supervisor
            log.warning("heartbeat failed: %s", exc)

    def serve(self) -> int:
        """Run until the mission ends (once) or a stop is requested; returns the exit code."""
        wd = watchdog_interval_s()
        period = min(self.cfg.link.heartbeat_s, wd) if wd else self.cfg.link.heartbeat_s
        self.heartbeat(status_t.STATE_STARTING)
        self._worker.start()
        sd_notify("READY=1")
        sd_notify(f"STATUS=mission running ({self.cfg.agent.robot_id})")
        try:
            while not self.stop.is_set():
                alive = self._worker.is_alive()
                if not alive and (self.once or self.exit_code):
                    break
                self.heartbeat(status_t.STATE_BUSY if alive else status_t.STATE_READY)
                stalled = alive and time.monotonic() - self.mission.last_progress > (
                    self.cfg.agent.stall_s
                )
                if wd and not stalled:
                    sd_notify("WATCHDOG=1")
                elif stalled:
                    log.error("mission made no progress for %.0f s", self.cfg.agent.stall_s)
                self.stop.wait(period)
        finally:
            self.request_stop("shutdown")
            sd_notify("STOPPING=1")
            self._worker.join(timeout=10.0)
            self.heartbeat(status_t.STATE_STOPPING)
        return self.exit_code


def run_daemon(cfg: AgentConfig, *, once: bool = False) -> int:
    """The composition root: bus, base, camera, daemon; signals; clean shutdown."""
    hub = None
    try:
        try:
            hub = ensure_hub(cfg.agent.lcm_url)
        except TransportError as exc:  # the edge's hub is not up yet: LCM connects later
            log.warning("%s; going on, LCM reconnects when it appears", exc)
        bus = Bus(cfg.agent.lcm_url, role="agent")
    except WireError as exc:
        log.error("LCM %s: %s", cfg.agent.lcm_url, exc)
        return 1
    try:
        base = open_base(cfg.base)
    except FirmwareBridgeError as exc:
        log.error("base on %s: %s", cfg.base.port, exc)
        bus.close()
        return 1
    guard = start_guard(cfg.base.port) if cfg.base.stop_guard else None
    try:
        camera = open_camera(cfg.camera)
    except FirmwareBridgeError as exc:
        log.error("camera: %s", exc)
        base.close()
        bus.close()
        if guard is not None:
            guard.close()
        return 1
    recording = None
    if cfg.agent.record_lcm:
        from lcmtypes.record import record

        try:
            recording = record(bus, cfg.agent.record_lcm)
        except (OSError, ValueError) as exc:  # the mission runs; what was asked is said
            log.error("agent.record_lcm %s: cannot record: %s", cfg.agent.record_lcm, exc)
    daemon = Daemon(cfg, base, camera, bus, once=once)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        daemon.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        return daemon.serve()
    finally:
        if recording is not None:
            recording.close()
            log.info("LCM recording %s: %d messages", recording.path, recording.events)
        camera.close()
        base.close()
        bus.close()
        if guard is not None:
            guard.close()
        if hub is not None:
            hub.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="robocloud-agent", description=__doc__.split("\n")[0])
    ap.add_argument("--config", required=True, help="agent TOML file (see deploy/agent.toml)")
    ap.add_argument("--once", action="store_true", help="exit after one mission")
    ap.add_argument("--log-level", default=None, help="override agent.log_level")
    args = ap.parse_args(argv)
    logging.basicConfig(
        stream=sys.stderr, level=logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        log.error("bad configuration: %s", exc)
        return 2
    a = cfg.agent
    try:
        setup_logging(args.log_level or a.log_level, a.log_file, a.log_max_bytes, a.log_backups)
    except OSError as exc:
        log.error("bad configuration: agent.log_file: %s", exc)
        return 2
    return run_daemon(cfg, once=args.once)


if __name__ == "__main__":
    sys.exit(main())
