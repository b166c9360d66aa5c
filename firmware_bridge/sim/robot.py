"""The emulated robot as its own process: the Create 2 emulator on a pseudo-terminal plus the
simulated RGB-D camera rendering the world from the emulator's true pose, served on a socket.

    python -m firmware_bridge.sim.robot --world demo|FILE|--generate SEED \\
        --camera unix:/tmp/robocloud-camera.sock [--time-scale 1] [--rate 30] [--seed 0] \\
        [--serial-link PATH] [--ready-file F] [--truth F] [--write-world FILE]

When ready it prints one JSON line on stdout (and writes it to --ready-file):
    {"serial": <device path for pyserial>, "pty": "/dev/pts/N", "camera": <address>,
     "world": <name>, "time_scale": s, "start_pose": [x, y, theta], "pid": n}
then runs until SIGINT/SIGTERM. Touching a wall, table or object presses the emulated bumper.
The agent opens "serial" with its OI driver and reads frames with
`firmware_bridge.camera.remote.RemoteCamera(camera)`; it never imports Open3D. Frames are stamped
with, and paced in, the emulator's time, so `--time-scale` applies to base and camera alike.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from firmware_bridge.errors import FirmwareBridgeError
from firmware_bridge.sim.camera import SimulatedCamera
from firmware_bridge.sim.contact import bumper, obstacles
from firmware_bridge.sim.server import CameraServer
from firmware_bridge.sim.truth import truth_document
from firmware_bridge.sim.world import World, load_world

log = logging.getLogger(__name__)

DEFAULT_CAMERA = "unix:/tmp/robocloud-camera.sock"


class EmulatedRobot:
    """Emulator + simulated camera + camera server, sharing the emulator's true pose and clock."""

    def __init__(
        self,
        world: World,
        camera_address: str = DEFAULT_CAMERA,
        *,
        time_scale: float = 1.0,
        rate_hz: float | None = 30.0,
        seed: int = 0,
        start_pose: tuple[float, float, float] | None = None,
        serial_link: str | None = None,
        wheel_slip: float = 0.0,
        encoder_noise_ticks: int = 0,
        appearance_seed: int | None = None,
    ):
        from firmware_bridge.emulator import Create2Emulator

        self.world = world
        self.start_pose = start_pose or world.start
        self.emulator = Create2Emulator(
            seed=seed,
            wheel_slip=wheel_slip,
            encoder_noise_ticks=encoder_noise_ticks,
            time_scale=time_scale,
            start_pose=self.start_pose,
            link_path=serial_link,
        )
        clock = self.emulator.clock
        self.camera = SimulatedCamera(
            world,
            self.emulator.true_pose,
            rate_hz=rate_hz,
            clock=clock.now,
            time_scale=time_scale,
            seed=seed,
            snapshot=self.emulator.snapshot,
            appearance_seed=appearance_seed,
        )
        self.server = CameraServer(self.camera, camera_address, mount=self.camera.mount)
        self._obstacles = obstacles(world)
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self.contacts = 0  # times the bumper was pressed by touching the world

    def _watch_contacts(self) -> None:
        """Press the emulator's bumper while the base touches a wall, table or object
        (the emulated base is not stopped physically; the driver's bump safety stop is)."""
        pressed: str | None = None
        while not self._stop.wait(0.02):
            side = bumper(self._obstacles, self.emulator.true_pose())
            if side is not None:
                if side != pressed:
                    self.contacts += 1
                    log.info("emulated robot: bumper %s at %s", side, self.emulator.true_pose())
                self.emulator.bump(side, duration_s=0.1)
            pressed = side

    def start(self) -> dict[str, Any]:
        port = self.emulator.start()
        self.server.start()
        self._monitor = threading.Thread(target=self._watch_contacts, name="contacts", daemon=True)
        self._monitor.start()
        return self.info(port)

    def info(self, port: str | None = None) -> dict[str, Any]:
        return {
            "serial": port or self.emulator.port,
            "pty": self.emulator.pty_path,
            "camera": self.server.address,
            "world": self.world.name,
            "time_scale": self.emulator.time_scale,
            "start_pose": list(self.start_pose),
            "pid": os.getpid(),
        }

    def stop(self) -> None:
        self._stop.set()
        if self._monitor is not None:
            self._monitor.join(timeout=5)
        self.server.stop()
        self.emulator.stop()

    def __enter__(self) -> EmulatedRobot:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _pose(s: str) -> tuple[float, float, float]:
    try:
        x, y, deg = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"want x,y,heading_deg, got {s!r}") from None
    return x, y, math.radians(deg)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_bridge.sim.robot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--world", default="demo", help="world name or .toml/.json file (default demo)")
    ap.add_argument(
        "--generate",
        type=int,
        default=None,
        metavar="SEED",
        help="a generated room (firmware_bridge.sim.generate) instead of --world",
    )
    ap.add_argument(
        "--write-world", type=Path, default=None, help="with --generate: also write the world file"
    )
    ap.add_argument("--camera", default=DEFAULT_CAMERA, help="unix:/path or tcp:127.0.0.1:PORT")
    ap.add_argument("--time-scale", type=float, default=1.0, help="emulated s per wall s")
    ap.add_argument(
        "--rate", type=float, default=30.0, help="camera Hz in emulated time; 0 = unpaced"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", type=_pose, default=None, help="x,y,heading_deg (default: world's)")
    ap.add_argument("--serial-link", default=None, help="path of the serial device symlink")
    ap.add_argument("--wheel-slip", type=float, default=0.0)
    ap.add_argument("--encoder-noise", type=int, default=0)
    ap.add_argument("--appearance-seed", type=int, default=None, help="re-colour the scene")
    ap.add_argument("--ready-file", type=Path, default=None, help="also write the ready JSON here")
    ap.add_argument("--truth", type=Path, default=None, help="write the world's ground truth JSON")
    ap.add_argument("--log-level", default="INFO")
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip
    try:
        if args.generate is not None:
            from firmware_bridge.sim.generate import generate, write_world

            if args.write_world is not None:
                write_world(args.generate, args.write_world)
            world = generate(args.generate)
        else:
            world = load_world(args.world)
        robot = EmulatedRobot(
            world,
            args.camera,
            time_scale=args.time_scale,
            rate_hz=args.rate if args.rate > 0 else None,
            seed=args.seed,
            start_pose=args.start,
            serial_link=args.serial_link,
            wheel_slip=args.wheel_slip,
            encoder_noise_ticks=args.encoder_noise,
            appearance_seed=args.appearance_seed,
        )
        if args.truth is not None:
            doc = truth_document(world)
            args.truth.write_text(json.dumps(doc, indent=2), encoding="utf-8")
        info = robot.start()
    except (FirmwareBridgeError, ValueError, OSError) as exc:
        print(f"emulated robot: {exc}", file=sys.stderr)
        return 2
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    line = json.dumps(info)
    if args.ready_file is not None:
        args.ready_file.write_text(line + "\n", encoding="utf-8")
    print(line, flush=True)
    log.info("emulated robot ready: serial %s, camera %s", info["serial"], info["camera"])
    try:
        done.wait()
    finally:
        robot.stop()
        log.info("emulated robot stopped (%d frames served)", robot.server.stats.frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
