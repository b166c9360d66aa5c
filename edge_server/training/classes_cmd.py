"""`robocloud classes [--model-dir DIR] [--json]`: what a model knows, how well, from where.

One line per class: held-out accuracy (single view) and how it was measured, the training
sources (shipped data set, mesh files, LCM-log views, learned exemplars) and how many rows of
each the model keeps. A model from `robocloud train --meshes` / `robocloud label` carries this
in its card (`classes_info`); for the shipped model it is measured here on its held-out check
views (voter_check.npz: 240 views of the 41 held-out instances).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model-dir", type=Path, default=Path("models/recognition"))
    p.add_argument("--json", action="store_true")


def listing(model_dir: Path) -> list[dict[str, Any]]:
    from edge_server.recognition.recognizer import Recognizer
    from edge_server.training.base_model import load_base

    rec = Recognizer.from_model_dir(model_dir, with_matcher=False)
    card = rec.card.raw
    info = card.get("classes_info", {})
    base = load_base(model_dir)
    won = rec.voter.vote(base.ho_feat).winner if base.ho_feat.shape[0] else np.zeros(0, int)
    rows = []
    for k, c in enumerate(rec.classes):
        mine = base.ho_label == k
        measured = float(np.mean(won[mine] == k)) if mine.any() else None
        entry = info.get(c, {})
        ho = entry.get("held_out") or {}
        kinds = entry.get("sources") or {
            s["kind"]: 1 for s in base.sources if s["label"] == c
        }  # fmt: skip
        lomo = str(ho.get("method", "")).startswith("leave")
        rows.append({
            "class": c,
            "held_out_accuracy": ho.get("after") if lomo else measured,
            "held_out_views": int(ho.get("views", 0)) if lomo else int(mine.sum()),
            "method": ho.get("method") if lomo else (
                "held-out views in the model (single view)" if mine.any() else "not measured"),
            "sources": kinds,
            "support_vectors": int(np.sum(base.sv_label == k)),
            "matcher_views": int(np.sum(base.m_label == k)),
            "calibration_views": int(np.sum(base.cal_label == k)),
        })  # fmt: skip
    return rows


def run(args: argparse.Namespace) -> int:
    import sys

    from edge_server.errors import EdgeError

    try:
        rows = listing(args.model_dir)
    except EdgeError as exc:
        print(f"robocloud classes: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{args.model_dir} ({Path(args.model_dir).resolve()}): {len(rows)} classes")
    print(f"{'class':<14}{'held-out':>9}{'views':>7}  {'SVs':>5} {'matcher':>7}  sources")
    for r in rows:
        acc = "-" if r["held_out_accuracy"] is None else f"{100 * r['held_out_accuracy']:.1f}%"
        src = ", ".join(f"{k} ({n})" for k, n in r["sources"].items())
        tag = " [leave-one-mesh-out]" if str(r["method"]).startswith("leave") else ""
        print(f"{r['class']:<14}{acc:>9}{r['held_out_views']:>7}  {r['support_vectors']:>5} "
              f"{r['matcher_views']:>7}  {src}{tag}")  # fmt: skip
    return 0
