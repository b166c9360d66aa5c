"""`robocloud label LOG --request ID --as LABEL --model-dir OUT`: teach a class from the robot's
own views.

LOG is an LCM log of a mission (lcm-logger's format: the agent writes one with `[agent]
record_lcm`, the demo with lcm-logger). The views of object request ID (`RC_VIEW`, first
attempt of each view index, skipped viewpoints left out) are decoded with the project's codec,
described like the daemon does (ESF sets, the model's seed) and added to the model as views of
LABEL — a new class, or more views of a known one — through the same incremental training and
atomic swap as `robocloud train --meshes` (edge_server/training/byo.py). Several `--request`s
may be given; each is one source (re-labelling the same request replaces its views).

    robocloud label LOG --list            # the requests in the log: views, the edge's answer
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import TrainingError

log = logging.getLogger(__name__)
MIN_POINTS = 50


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help="an LCM log (lcm-logger's format)")
    p.add_argument("--request", action="append", default=[], help="request id (repeatable)")
    p.add_argument("--as", dest="label", help="the class label to teach")
    p.add_argument("--model-dir", type=Path, help="the model link OUT (as robocloud train)")
    p.add_argument("--base", type=Path, default=None, help="default: OUT if it exists")
    p.add_argument("--tolerance", type=float, default=0.01)
    p.add_argument("--force", action="store_true")
    p.add_argument("--list", action="store_true", help="list the log's requests and exit")


def read_log(path: Path) -> tuple[dict[str, dict[int, Any]], dict[str, str]]:
    """(request id → view index → view_t (first attempt, not skipped), request → answer)."""
    import lcm

    from lcmtypes import robocloud as rc

    if not path.is_file():
        raise TrainingError(f"{path}: no LCM log there")
    views: dict[str, dict[int, Any]] = defaultdict(dict)
    answers: dict[str, str] = {}
    try:
        events = lcm.EventLog(str(path), "r")
    except (OSError, ValueError) as exc:
        raise TrainingError(f"{path}: cannot read the LCM log: {exc}") from exc
    try:
        for ev in events:
            kind = str(ev.channel).split(".", 1)[0]
            try:
                if kind == "RC_VIEW":
                    v = rc.view_t.decode(ev.data)
                    if not v.skipped and int(v.view_index) not in views[v.request_id]:
                        views[v.request_id][int(v.view_index)] = v
                elif kind == "RC_RESULT":
                    r = rc.result_t.decode(ev.data)
                    answers[str(r.request_id)] = f"{r.label} (mission said {r.mission_label})"
            except Exception as exc:  # another revision or truncated: skipped, said
                log.warning("label: %s message does not decode: %s", ev.channel, exc)
    except OSError:  # the end of a log read with EventLog, or a truncated tail
        pass
    finally:
        events.close()
    return dict(views), answers


def request_sources(path: Path, requests: list[str], label: str, esf_seed: int) -> list[Any]:
    """One SourceViews per request: its views' descriptor sets (TrainingError if unusable)."""
    from edge_server.recognition.esf import esf_set
    from edge_server.recognition.matcher import GROUPS
    from edge_server.training.incremental import SourceViews
    from lcmtypes import codec

    views, _ = read_log(path)
    problems, out = [], []
    for req in requests:
        got = views.get(req)
        if not got:
            problems.append(f"{path}: no views of request {req!r} (robocloud label LOG --list)")
            continue
        raw, idx = [], []
        for i, v in sorted(got.items()):
            try:
                pts, _ = codec.decode(bytes(v.cloud), max_points=400_000)
            except Exception as exc:
                problems.append(f"{path}: request {req} view {i}: bad payload: {exc}")
                continue
            if pts.shape[0] < MIN_POINTS:
                continue
            raw.append(esf_set(np.asarray(pts, np.float64), seed=esf_seed, groups=GROUPS,
                               raw=True))  # fmt: skip
            idx.append(i)
        if not raw:
            problems.append(f"{path}: request {req}: no view with >= {MIN_POINTS} points")
            continue
        r = np.array(raw, dtype=np.float64)
        full = r.sum(axis=1)
        esf = (full / full.sum(axis=1, keepdims=True)).astype(np.float32)
        sets = (r / np.clip(r.sum(axis=2, keepdims=True), 1e-12, None)).astype(np.float32)
        digest = hashlib.sha256(r.tobytes()).hexdigest()[:16]
        out.append(SourceViews(label, "log", f"log:{req}:{digest}",
                               f"{path.name} request {req} ({len(idx)} views)", sets, esf,
                               np.array(idx), matcher_all=True))  # fmt: skip
    if problems:
        raise TrainingError("\n".join(problems))
    return out


def run(args: argparse.Namespace) -> int:
    import json

    from edge_server.errors import EdgeError
    from edge_server.training import byo
    from edge_server.training.train_cmd import default_base
    from edge_server.training.user_classes import LABEL_RE

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if args.list:
            views, answers = read_log(args.log)
            for req, vs in views.items():
                print(f"{req}: {len(vs)} views; edge answered {answers.get(req, '-')}")
            return 0
        if not args.request or not args.label or args.model_dir is None:
            raise TrainingError("give --request ID, --as LABEL and --model-dir OUT")
        if not LABEL_RE.match(args.label):
            raise TrainingError(f"label {args.label!r}: lower-case letters, digits, '_' or '-'")
        base = default_base(args.model_dir, args.base).resolve()
        seed = int(json.loads((base / "model_card.json").read_text())["esf"]["seed"])
        sources = request_sources(args.log, args.request, args.label, seed)
        report = byo.run(base, args.model_dir, sources, False, args.tolerance, args.force,
                         "robocloud label " + " ".join(sys.argv[2:]))  # fmt: skip
    except TrainingError as exc:
        for line in str(exc).splitlines():
            print(f"robocloud label: {line}", file=sys.stderr)
        return 1 if "rejected" in str(exc) else 2
    except EdgeError as exc:
        print(f"robocloud label: {exc}", file=sys.stderr)
        return 2
    old = report["old_classes_accuracy"]
    print(f"{args.model_dir} -> {report['path']}: '{args.label}' from "
          f"{sum(s.train_esf.shape[0] for s in sources)} views of {len(sources)} request(s); "
          f"old classes held-out accuracy {old['before']:.3f} -> {old['after']:.3f}")  # fmt: skip
    return 0
