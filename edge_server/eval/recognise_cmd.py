"""`robocloud recognise`: one object's views through the daemon's recognition path, offline.

    robocloud recognise VIEW.ply [VIEW.pcd ...] [--json] [--model-dir models/recognition]
                        [--psi openset|votes] [--psi-thr X] [--frame] [--height M] [--tilt-deg D]

Each file is one segmented view of the same object (PLY or PCD point cloud, camera frame,
metres). It goes the way a view goes through the edge daemon: encoded by the project's codec at
the robot's 1 mm bound, decoded and recognised by the worker (`edge_server.daemon.worker`),
fused and scored by the configured confidence (`edge_server.recognition.openset.Confidence`),
and judged by the gate (`edge_server.cloud.gate.decide`, Ψthr from the model card unless
--psi-thr) — without asking the public cloud. With --frame each file is a whole organized
RGB-D frame instead (a 16-bit depth PNG in millimetres, Kinect intrinsics, the camera's
--height and --tilt-deg); the agent's segmentation runs first and the cluster nearest the
image centre is the view.

Prints one line per view (label, votes Ψ, decision margin, novelty, p-value), then the fused
label, the confidence, the threshold and doubtful yes/no; --json prints the same as one object:
{"views": [{"file", "label", "psi_votes", "decision_margin", "novelty", "p_value", "n_points",
"error"}], "label", "confidence", "psi", "threshold", "doubtful", "route"}.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import EdgeError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("views", nargs="+", type=Path, help="PLY/PCD views of one object")
    p.add_argument("--model-dir", type=Path, default=Path("models/recognition"))
    p.add_argument("--psi", choices=("openset", "votes"), default="openset")
    p.add_argument("--psi-thr", type=float, default=None, help="override the card's Ψthr")
    p.add_argument("--min-view-agreement", type=float, default=0.5)
    p.add_argument("--json", action="store_true")
    p.add_argument("--frame", action="store_true", help="files are 16-bit depth PNGs (mm)")
    p.add_argument("--height", type=float, default=1.1, help="--frame: camera height, m")
    p.add_argument("--tilt-deg", type=float, default=40.0, help="--frame: downward pitch")


def read_points(path: Path) -> np.ndarray:
    """(N, 3) float64 points of a PLY or PCD file (EdgeError if unreadable or empty)."""
    if path.suffix.lower() not in (".ply", ".pcd"):
        raise EdgeError(f"{path}: expected a .ply or .pcd point cloud")
    if not path.is_file():
        raise EdgeError(f"{path}: no such file")
    import open3d as o3d

    pc = o3d.io.read_point_cloud(path)
    pts = np.asarray(pc.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] == 0:
        raise EdgeError(f"{path}: no points")
    return pts


def segment_frame(path: Path, height_m: float, tilt_deg: float) -> np.ndarray:
    """The agent's segmentation of a depth PNG; the cluster nearest the image centre."""
    import cv2

    from agent.perception import PerceptionConfig, segment
    from firmware_bridge.camera.base import Frame, Intrinsics, Mount

    depth_mm = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth_mm is None or depth_mm.ndim != 2:
        raise EdgeError(f"{path}: not a single-channel depth PNG")
    intr = Intrinsics.kinect()
    if depth_mm.shape != (intr.height, intr.width):
        raise EdgeError(f"{path}: depth is {depth_mm.shape}, Kinect intrinsics want 480x640")
    depth = depth_mm.astype(np.float32) / 1000.0
    frame = Frame(np.zeros((*depth.shape, 3), np.uint8), depth, intr, 0.0,
                  Mount(height_m=height_m, tilt_rad=math.radians(tilt_deg)))  # fmt: skip
    seg = segment(frame, PerceptionConfig())
    if not seg.objects:
        raise EdgeError(f"{path}: the segmentation found no object")
    centre = np.array([intr.width / 2, intr.height / 2])

    def off_centre(o: Any) -> float:
        idx = np.asarray(o.pixel_index)
        uv = np.stack([idx % intr.width, idx // intr.width], axis=1)
        return float(np.linalg.norm(uv.mean(axis=0) - centre))

    best = min(seg.objects, key=off_centre)
    return np.asarray(best.points_cam, dtype=np.float64)


def recognise_files(args: argparse.Namespace) -> dict[str, Any]:
    """The whole path for the given files; the result printed by `run`."""
    from edge_server.cloud.config import GateConfig, LatencyConfig
    from edge_server.cloud.gate import decide
    from edge_server.daemon import worker
    from edge_server.recognition.openset import Confidence
    from lcmtypes import codec

    worker.init(str(args.model_dir))
    conf = Confidence.from_model_dir(args.model_dir, args.psi, args.min_view_agreement)
    views: list[dict[str, Any]] = []
    answers = []
    for i, path in enumerate(args.views):
        row: dict[str, Any] = {"file": str(path), "label": None, "error": ""}
        try:
            pts = (
                segment_frame(path, args.height, args.tilt_deg) if args.frame else read_points(path)
            )
            outcome = worker.recognise(codec.encode(pts.astype(np.float32)), i)
        except (EdgeError, ValueError) as exc:
            row["error"] = str(exc)
            views.append(row)
            continue
        a = outcome.answer
        if a is None:
            row["error"] = f"{outcome.error}: {outcome.detail}"
            views.append(row)
            continue
        answers.append(a)
        p = conf.calibration.p_view(a) if conf.calibration else None
        ref = a.ref_distance if math.isfinite(a.ref_distance) else None
        row.update(label=a.label, psi_votes=a.psi, decision_margin=a.decision_margin,
                   novelty=a.novelty, p_value=p, n_points=a.n_points, ref_distance=ref)  # fmt: skip
        views.append(row)
    thr = args.psi_thr if args.psi_thr is not None else conf.threshold
    out: dict[str, Any] = {"views": views, "psi": args.psi, "threshold": thr}
    if not answers:
        out.update(label="unknown", confidence=None, doubtful=True, route="no_views")
        return out
    fused = conf.fuse(answers)
    gate = GateConfig()
    d = decide(fused.psi, fused.label, fused.label == worker_other(args.model_dir), thr,
               gate.t_tol_ms, LatencyConfig().cold_start_ms)  # fmt: skip
    out.update(label=fused.label, confidence=fused.psi, doubtful=d.doubtful,
               route=d.route.value, winning_view=fused.winning_view)  # fmt: skip
    return out


def worker_other(model_dir: Path) -> str:
    card = json.loads((model_dir / "model_card.json").read_text())
    return str(card["other_class"])


def run(args: argparse.Namespace) -> int:
    out = recognise_files(args)
    if args.json:
        print(json.dumps(out))
        return 0 if out["route"] != "no_views" else 1
    for v in out["views"]:
        if v["error"]:
            print(f"view {v['file']}: error: {v['error']}")
            continue
        p = "-" if v["p_value"] is None else f"{v['p_value']:.3f}"
        print(f"view {v['file']}: {v['label']}  votes Ψ {v['psi_votes']:.3f}  "
              f"margin {v['decision_margin']:.3f}  novelty {v['novelty']:.4f}  p {p}  "
              f"({v['n_points']} points)")  # fmt: skip
    c = "-" if out["confidence"] is None else f"{out['confidence']:.3f}"
    print(f"fused: {out['label']}  confidence ({out['psi']}) {c}  Ψthr {out['threshold']:.4f}  "
          f"doubtful: {'yes' if out['doubtful'] else 'no'}  route: {out['route']}")  # fmt: skip
    return 0 if out["route"] != "no_views" else 1
