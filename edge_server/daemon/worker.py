"""What runs in the recognition worker processes: decode + ESF + voter for one view.

Each worker process loads the recogniser (its own ONNX session) once, in `init`. `recognise`
returns plain data (picklable) and never raises for bad input: a payload that does not decode
or a degenerate cloud comes back as an error code, so one bad view cannot break the pool.
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edge_server.detection.crops import crop_bgr
from edge_server.detection.proposals import CameraGeometry
from edge_server.errors import EdgeError
from edge_server.map.localisation import CameraModel, Pose2D, localise_box
from edge_server.recognition import Recognizer, ViewAnswer
from lcmtypes import codec, images
from lcmtypes.codec import rans
from lcmtypes.errors import CodecError, PayloadError

log = logging.getLogger(__name__)
_recognizer: Recognizer | None = None
_detector: Any = None
PR_SET_PDEATHSIG = 1  # <sys/prctl.h>
KEEP_POINTS = 4096  # points of a view handed back for the knowledge loop (its store keeps 4096)


@dataclass(frozen=True)
class ViewOutcome:
    """answer: the recogniser's answer or None; error: "" or "bad_payload" / "recognition";
    centroid_cam: mean of the view's points in the camera frame (for localisation);
    decode_ms / total_ms: time spent in the worker."""

    answer: ViewAnswer | None
    error: str
    detail: str
    centroid_cam: tuple[float, float, float] | None
    n_points: int
    decode_ms: float
    total_ms: float
    points: np.ndarray | None = None  # up to KEEP_POINTS of the view's points (knowledge loop)


def _die_with_parent() -> None:
    """Linux: have the kernel kill this worker when the daemon dies (even by SIGKILL), so no
    orphaned recognition process outlives it."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux: the pool's own shutdown still applies
        log.debug("prctl(PR_SET_PDEATHSIG) unavailable")


def init(model_dir: str, detector_dir: str = "", nice: int = 0) -> None:
    """Process-pool initializer: load the models once per worker. nice: added to the worker's
    priority (0-19), so that on a busy edge the daemon's event loop, which answers the public
    cloud's deadlines, preempts its own recognition work (docs/cloud.md, deadline)."""
    _die_with_parent()
    load(model_dir, detector_dir, nice)


def load(model_dir: str, detector_dir: str = "", nice: int = 0) -> None:
    """Load the models into this process (a pool worker's `init`, a Ray actor's constructor)."""
    global _recognizer, _detector
    if nice:
        try:
            os.nice(nice)
        except OSError as exc:  # never fatal: only the priority is lost
            log.warning("worker: cannot lower priority by %d: %s", nice, exc)
    _recognizer = Recognizer.from_model_dir(Path(model_dir))
    # compile or load every numba kernel and the ONNX session now, not in the first view
    rans.warm_up_kernels()
    _recognizer.warm_up()
    if detector_dir:
        from edge_server.detection import Detector

        _detector = Detector.from_model_dir(Path(detector_dir))


def ping() -> int:
    """The pool's liveness probe after a rebuild: the worker initialised (models loaded)."""
    if _recognizer is None:
        raise EdgeError("worker not initialised")
    return os.getpid()


@dataclass(frozen=True)
class ImageDetection:
    """One box of the 2D path: label, Ψ, other flag, box (px), map position, the JPEG crop."""

    label: str
    psi: float
    is_other: bool
    box: tuple[float, float, float, float]
    xyz: tuple[float, float, float] | None
    crop_jpeg: bytes


def detect_image(
    jpeg: bytes, depth_png: bytes, camera: CameraModel, pose: Pose2D
) -> tuple[list[ImageDetection], str]:
    """Run the 2D detector on one RC_IMAGE frame; ([], error) for a bad payload."""
    if _detector is None:
        return [], "no detector configured"
    try:
        rgb = images.decode_jpeg(jpeg)
        depth = images.decode_depth_png(depth_png)
    except PayloadError as exc:
        return [], f"bad_payload: {exc}"
    m = camera.extrinsics()
    # mounting over the floor from the extrinsics: height of the optical centre, and the pitch
    # of the optical axis below the horizon
    geom = CameraGeometry(camera.fx, camera.fy, camera.cx, camera.cy, float(m[2, 3]),
                          float(math.asin(max(-1.0, min(1.0, -m[2, 2])))))  # fmt: skip
    try:
        found = _detector.detect(rgb, depth if depth.shape == rgb.shape[:2] else None, geom)
    except EdgeError as exc:
        return [], f"recognition: {exc}"
    out = []
    for d in found:
        try:
            p = localise_box(d.box, depth, camera, pose)
            xyz: tuple[float, float, float] | None = (float(p[0]), float(p[1]), float(p[2]))
        except EdgeError:
            xyz = None
        ok, buf = cv2.imencode(".jpg", crop_bgr(rgb, d.box), [cv2.IMWRITE_JPEG_QUALITY, 90])
        x0, y0, x1, y1 = (float(v) for v in d.box)
        det = ImageDetection(d.label, float(d.psi), bool(d.is_other), (x0, y0, x1, y1), xyz,
                             buf.tobytes() if ok else b"")  # fmt: skip
        out.append(det)
    return out, ""


def recognise(cloud: bytes, view_index: int, max_points: int = 400_000) -> ViewOutcome:
    t0 = time.perf_counter()
    assert _recognizer is not None, "worker not initialised"
    try:
        # shape only: the recogniser never reads colour (skipping it: ~1/3 of a view's time)
        points, _ = codec.decode(cloud, max_points=max_points, colours=False)
    except CodecError as exc:
        return ViewOutcome(None, "bad_payload", str(exc), None, 0, 0.0, _ms(t0))
    t1 = time.perf_counter()
    pts = np.asarray(points, dtype=np.float64)
    centroid: tuple[float, float, float] | None = None
    if len(pts):
        m = pts.mean(axis=0)
        centroid = (float(m[0]), float(m[1]), float(m[2]))
    try:
        answer = _recognizer.classify_view(pts, view=view_index)
    except EdgeError as exc:
        return ViewOutcome(None, "recognition", str(exc), centroid, len(pts), _ms(t0, t1), _ms(t0))
    keep = pts
    if len(pts) > KEEP_POINTS:
        keep = pts[np.random.default_rng(0).choice(len(pts), KEEP_POINTS, replace=False)]
    return ViewOutcome(answer, "", "", centroid, len(pts), _ms(t0, t1), _ms(t0), keep)


def _ms(t0: float, t1: float | None = None) -> float:
    return ((time.perf_counter() if t1 is None else t1) - t0) * 1000.0
