"""Writes a Rerun recording (.rrd) of the edge's work: views, answers, path, map objects, grid.

Entity layout (all positions in the robot's map frame, metres, Z up):
- `world/<robot>/views/<request>/view_<i>`: the view's decoded cloud (Points3D, up to
  `max_points`, coloured by view index) — one entity per view;
- `crops/<robot>/<request>/view_<i>`: the colour crop the agent sent (EncodedImage, JPEG), also
  at `latest_crop/<robot>` scaled onto a fixed 256 px canvas, so that the viewer never takes it
  for a video (the default layout shows that one: the crop of the view at the timeline's cursor);
- `log/<robot>/views`, `log/<robot>/results`: per-view answers (label, Ψ) and the fused result
  (label, source, confidence, mission label, the gate's route) as TextLog lines;
- `world/<robot>/results/<request>`: the fused label at the localised object centre (Points3D);
- `world/<robot>/path`: the robot's path (LineStrips3D), `world/<robot>/base`: its heading;
- `world/map/<frame>/objects/<instance>`: a semantic-map object with its label, source,
  confidence and observations (Points3D + AnyValues); removed objects are cleared;
- `world/map/<frame>/grid` (a textured quad at z = 0) and `grid/<frame>` (the same image for a
  2D view): the occupancy grid, unknown grey, free white, occupied black.

Time: the `edge_time` timeline (seconds since the epoch: the daemon's clock live, the log's
event times in a replay). Every method logs and counts its own failure (`errors`) and returns:
visual debugging never breaks the daemon.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt

from edge_server.errors import VizError
from edge_server.map.localisation import CameraModel, Pose2D, camera_to_map
from edge_server.map.occupancy import OccupancyGrid

log = logging.getLogger(__name__)
P = ParamSpec("P")
R = TypeVar("R")
SOURCE_NAMES = {0: "mission", 1: "public", 2: "unknown", 3: "learned"}
VIEW_COLOURS = np.array(
    [[230, 80, 60], [60, 160, 230], [90, 200, 90], [230, 190, 50], [180, 90, 220], [60, 200, 190]],
    dtype=np.uint8,
)
SOURCE_COLOURS = {0: (60, 160, 230), 1: (230, 140, 40), 2: (150, 150, 150), 3: (120, 200, 80)}


def _import_rerun() -> Any:
    """rerun, with its OpenTelemetry tracing off (`TELEMETRY_ENABLED`, read at import). The SDK
    writing a file sends nothing; the viewer's usage analytics are turned off by `serve_web`
    (`rerun analytics disable`) before it starts."""
    os.environ.setdefault("TELEMETRY_ENABLED", "false")
    try:
        import rerun as rr
    except ImportError as exc:  # the optional extra is not installed
        raise VizError(
            "Rerun recordings need the optional 'viz' extra: pip install 'robocloud[viz]'"
        ) from exc
    return rr


def guarded(fn: Callable[P, R]) -> Callable[P, R | None]:
    """A method that logs and counts (`self.errors`) its failure instead of raising."""

    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R | None:
        self = args[0]
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # a recording must never break the daemon
            self.errors += 1  # type: ignore[attr-defined]
            log.warning("rerun: %s failed: %s: %s", fn.__name__, type(exc).__name__, exc)
            return None

    wrapper.__name__ = fn.__name__
    wrapper.__doc__ = fn.__doc__
    return wrapper


def _safe(name: str) -> str:
    """An entity path part: no '/', no spaces, bounded."""
    out = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))[:80]
    return out or "_"


class Recorder:
    """One `.rrd` file. Thread-safe (a lock around every log call); `close()` flushes it."""

    def __init__(
        self,
        path: str | Path,
        *,
        app_id: str = "robocloud",
        max_points: int = 4096,
        grid_every_s: float = 2.0,
        path_min_step_m: float = 0.02,
    ) -> None:
        if max_points < 1 or grid_every_s < 0 or path_min_step_m < 0:
            raise VizError("max_points >= 1, grid_every_s >= 0, path_min_step_m >= 0")
        self.rr = _import_rerun()
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.stream = self.rr.RecordingStream(app_id)
            self.stream.save(str(self.path))
        except Exception as exc:
            raise VizError(f"cannot write a Rerun recording to {self.path}: {exc}") from exc
        self.max_points = int(max_points)
        self.grid_every_s = float(grid_every_s)
        self.path_min_step_m = float(path_min_step_m)
        self.errors = 0
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._paths: dict[str, list[tuple[float, float]]] = {}
        self._grid_logged: dict[str, float] = {}
        self._closed = False
        self.stream.log("world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.stream.send_blueprint(_blueprint())

    # ---- helpers ------------------------------------------------------------------------------
    def _at(self, t_s: float | None) -> None:
        self.stream.set_time("edge_time", timestamp=time.time() if t_s is None else float(t_s))

    def _count(self, kind: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1

    # ---- what the edge saw and said -----------------------------------------------------------
    @guarded
    def view(
        self,
        robot: str,
        request_id: str,
        index: int,
        points_cam: npt.NDArray[np.float64] | None,
        camera: CameraModel | None,
        pose: Pose2D,
        crop: bytes = b"",
        answer: tuple[str, float] | None = None,
        detail: str = "",
        t_s: float | None = None,
    ) -> None:
        """One view: its cloud (camera frame -> map frame), its crop (an image payload with the
        project's header, or a bare JPEG), and the view's own answer (label, Ψ) if any."""
        rr, base = self.rr, f"{_safe(robot)}/views/{_safe(request_id)}/view_{int(index)}"
        with self._lock:
            self._at(t_s)
            if points_cam is not None and camera is not None and len(points_cam):
                pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
                if len(pts) > self.max_points:
                    keep = np.random.default_rng(0).choice(len(pts), self.max_points, False)
                    pts = pts[np.sort(keep)]
                xyz = camera_to_map(pts, camera, pose)
                colour = VIEW_COLOURS[int(index) % len(VIEW_COLOURS)]
                self.stream.log(f"world/{base}", rr.Points3D(xyz, colors=colour, radii=0.004))
                self._count("clouds")
            jpeg = _jpeg(crop)
            if jpeg:
                path = f"crops/{_safe(robot)}/{_safe(request_id)}/view_{int(index)}"
                crop_img = rr.EncodedImage(contents=jpeg, media_type="image/jpeg")
                self.stream.log(path, crop_img)
                latest = fixed_canvas(jpeg)  # one size: the viewer took changing sizes for video
                if latest:
                    img = rr.EncodedImage(contents=latest, media_type="image/jpeg")
                    self.stream.log(f"latest_crop/{_safe(robot)}", img)
                self._count("crops")
            if answer is not None:
                text = f"{request_id} view {index}: {answer[0]} (Ψ {answer[1]:.3f})"
                self.stream.log(f"log/{_safe(robot)}/views", rr.TextLog(text, level="INFO"))
                self._count("view_labels")
            elif detail:
                text = f"{request_id} view {index}: no answer ({detail[:200]})"
                self.stream.log(f"log/{_safe(robot)}/views", rr.TextLog(text, level="WARN"))

    @guarded
    def result(self, res: Any, route: str | None = None, t_s: float | None = None) -> None:
        """A fused `result_t`, with the gate's route when known (live; a replayed log has no
        route on the wire)."""
        rr, robot = self.rr, _safe(res.header.robot_id)
        source = SOURCE_NAMES.get(int(res.source), str(res.source))
        conf = _score(source, float(res.confidence), "confidence {:.3f}")
        text = (
            f"{res.request_id}: {res.label} ({source}{conf}); mission said "
            f"{res.mission_label or '-'} (Ψ {float(res.mission_confidence):.3f}); "
            f"route {route or 'not recorded'}; views {res.views_received}/{res.views_expected}"
        )
        if res.error_code:
            text += f"; error {int(res.error_code)}: {str(res.detail)[:200]}"
        level = "WARN" if res.error_code or source == "unknown" else "INFO"
        with self._lock:
            self._at(t_s)
            self.stream.log(f"log/{robot}/results", rr.TextLog(text, level=level))
            xyz = [float(v) for v in res.object_xyz]
            if any(xyz) and all(math.isfinite(v) for v in xyz):
                self.stream.log(
                    f"world/{robot}/results/{_safe(res.request_id)}",
                    rr.Points3D([xyz], labels=[f"{res.label} ({source})"], radii=0.03,
                                colors=SOURCE_COLOURS.get(int(res.source), (200, 200, 200))),
                )  # fmt: skip
            self._count("results")

    @guarded
    def interim(self, msg: Any, t_s: float | None = None) -> None:
        """An `interim_t` (RC_INTERIM): the request's fused answer after one more view."""
        label = str(msg.label) or f"none ({str(msg.detail)[:200]})"
        text = (
            f"{msg.request_id} after view {msg.view_index} ({msg.views_answered}/"
            f"{msg.views_expected}): {label} (Ψ {float(msg.confidence):.3f}"
            f"{', doubtful' if msg.doubtful else ''}{', enough' if msg.enough else ''})"
        )
        with self._lock:
            self._at(t_s)
            self.stream.log(f"log/{_safe(msg.header.robot_id)}/views", self.rr.TextLog(text))
            self._count("interims")

    @guarded
    def pose(self, robot: str, pose: Pose2D, t_s: float | None = None) -> None:
        """A robot pose: extends the path (when it moved `path_min_step_m`) and the heading."""
        if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.theta)):
            return
        rr, name = self.rr, _safe(robot)
        with self._lock:
            pts = self._paths.setdefault(name, [])
            if pts and math.dist(pts[-1], (pose.x, pose.y)) < self.path_min_step_m:
                return
            pts.append((pose.x, pose.y))
            self._at(t_s)
            strip = [[x, y, 0.01] for x, y in pts]
            self.stream.log(f"world/{name}/path", rr.LineStrips3D([strip], colors=(240, 200, 0)))
            d = [0.25 * math.cos(pose.theta), 0.25 * math.sin(pose.theta), 0.0]
            self.stream.log(
                f"world/{name}/base",
                rr.Arrows3D(origins=[[pose.x, pose.y, 0.01]], vectors=[d], colors=(240, 200, 0)),
            )
            self._count("poses")

    @guarded
    def map_object(self, msg: Any, t_s: float | None = None) -> None:
        """A `map_object_t` (RC_MAP): added, changed or removed."""
        rr = self.rr
        path = f"world/map/{_safe(msg.map_frame)}/objects/{int(msg.instance_id)}"
        with self._lock:
            self._at(t_s)
            if msg.removed:
                self.stream.log(path, rr.Clear(recursive=False))
                self._count("objects_removed")
                return
            source = SOURCE_NAMES.get(int(msg.source), str(msg.source))
            score = _score(source, float(msg.confidence), "{:.2f}")
            label = f"{msg.label} ({source}{score}, {msg.n_observations} obs)"
            colour = SOURCE_COLOURS.get(int(msg.source), (200, 200, 200))
            self.stream.log(
                path,
                rr.Points3D([[float(v) for v in msg.xyz]], labels=[label], radii=0.06,
                            colors=colour, show_labels=True),
                rr.AnyValues(label=str(msg.label), source=source,
                             confidence=float(msg.confidence),
                             n_observations=int(msg.n_observations)),
            )  # fmt: skip
            self._count("objects")

    def grid_due(self, frame: str, t_s: float | None = None) -> bool:
        """Whether `grid(frame)` would log now (lets callers skip copying a grid)."""
        last = self._grid_logged.get(_safe(frame))
        now = time.time() if t_s is None else float(t_s)
        return last is None or now - last >= self.grid_every_s

    @guarded
    def grid(
        self, frame: str, grid: OccupancyGrid, t_s: float | None = None, force: bool = False
    ) -> None:
        """The occupancy grid of `frame`, at most every `grid_every_s` of `t_s` unless `force`."""
        now = time.time() if t_s is None else float(t_s)
        name = _safe(frame)
        if not force and not self.grid_due(frame, now):
            return
        h, w = grid.shape
        if h == 0 or w == 0:
            return
        rr = self.rr
        img = grid.to_image()  # row 0 = largest y
        x0, y0 = grid.origin
        x1, y1 = x0 + w * grid.resolution_m, y0 + h * grid.resolution_m
        rgb = np.repeat(img[:, :, None], 3, axis=2)
        with self._lock:
            self._grid_logged[name] = now
            self._at(now)
            self.stream.log(f"grid/{name}", rr.Image(img))
            self.stream.log(
                f"world/map/{name}/grid",
                rr.Mesh3D(
                    vertex_positions=[[x0, y1, 0.0], [x1, y1, 0.0], [x1, y0, 0.0], [x0, y0, 0.0]],
                    triangle_indices=[[0, 1, 2], [0, 2, 3]],
                    vertex_texcoords=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
                    albedo_texture=rgb,
                ),
            )
            self._count("grids")

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self.stream.flush()
                self.stream.disconnect()
            except Exception as exc:
                self.errors += 1
                log.warning("rerun: closing %s failed: %s", self.path, exc)


def _score(source: str, value: float, fmt: str) -> str:
    """ ", <score>", or "" for an answer that has none (unknown; a public service without scores,
    such as CloudSight, whose confidence is 0 on the wire) — never a made-up "0.00"."""
    if source == "unknown" or (source == "public" and value <= 0.0):
        return ""
    return ", " + fmt.format(value)


def _blueprint() -> Any:
    """The default layout: the map frame in 3D (clouds, path, objects, grid) beside the answers,
    the occupancy grid and the crop of the latest view (scrub the timeline for earlier ones)."""
    import rerun.blueprint as rrb

    right = rrb.Vertical(
        rrb.TextLogView(origin="/log", name="answers (per view, fused, route)"),
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/grid", name="occupancy grid"),
            rrb.Spatial2DView(origin="/latest_crop", name="latest crop"),
        ),
        row_shares=[1, 1],
    )
    main = rrb.Horizontal(
        rrb.Spatial3DView(origin="/world", name="map frame"), right, column_shares=[3, 2]
    )
    return rrb.Blueprint(main, collapse_panels=True)


LATEST_SIDE = 256  # px: the latest crop's canvas


def fixed_canvas(jpeg: bytes, side: int = LATEST_SIDE) -> bytes:
    """The crop scaled to fit a `side` x `side` grey canvas, centred, as JPEG; b"" if it does not
    decode. Rerun's viewer treats one entity's encoded images of changing size as a video stream
    and shows a toast that its dimensions changed; the latest crop always has one size."""
    import cv2

    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None or not img.size:
        return b""
    h, w = img.shape[:2]
    k = side / max(h, w)
    nh, nw = max(1, min(side, round(h * k))), max(1, min(side, round(w * k)))
    interp = cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR
    canvas = np.full((side, side, 3), 128, np.uint8)
    y0, x0 = (side - nh) // 2, (side - nw) // 2
    canvas[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(img, (nw, nh), interpolation=interp)
    ok, buf = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return bytes(buf) if ok else b""


def _jpeg(crop: bytes) -> bytes:
    """The JPEG inside a crop payload (project header + JPEG) or a bare JPEG; b"" if neither."""
    if not crop:
        return b""
    if crop[:2] == b"\xff\xd8":
        return bytes(crop)
    from lcmtypes import images
    from lcmtypes.errors import PayloadError

    try:
        return images.jpeg_body(crop)
    except PayloadError as exc:
        log.info("rerun: crop not logged: %s", exc)
        return b""
