"""`robocloud eval openset`: unfamiliar objects flagged, known accuracy, AURC, per family.

    robocloud eval openset [--model-dir models/recognition] [--cache /work/cache/openset]
                           [--workers 2] [--json] [--docs docs/openset] [--calibrate]

Renders the evaluation's views once into the cache (calibration and held-out instances of the
known classes, two instances of each unfamiliar family, the negative universe of
`edge_server.training.negatives`; `scripts/fetch_openset_meshes.sh` must have unpacked the
Debian meshes), runs the shipped recogniser on them and compares the methods of
`edge_server.eval.openset`. `--calibrate` writes `openset_negatives.npz` (the negative
reference views), `openset.npz` and the card's `openset` section (threshold chosen on the
calibration instances) into the model directory.
--json prints {"default", "methods": {m: {"unfamiliar_flagged", "known_accuracy",
"known_to_cloud", "aurc", ...}}, "families", "sources", "calibration", "sets"}.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    from edge_server.eval.openset_data import DEFAULT_CACHE

    p.add_argument("--model-dir", type=Path, default=Path("models/recognition"))
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--docs", type=Path, default=None, help="write openset.json + plots here")
    p.add_argument("--calibrate", action="store_true",
                   help="write openset.npz and the card openset section")  # fmt: skip


NEG_FILE = "openset_negatives.npz"
NEG_VIEW_STEP = 2  # every 2nd of the 16 planar views (45 deg apart): half the per-view scan


def write_negatives(model_dir: Path, cache: Path) -> dict[str, Any]:
    """The negative reference views (`ReferenceViews`) from the cached negative universe into
    the model directory; the card's `openset.negatives` entry is returned and written (the rest
    of the section is kept until `write_calibration` replaces it)."""
    from edge_server.eval.openset_data import load_cache
    from edge_server.recognition.matcher import ReferenceViews
    from edge_server.training.negatives import KINDS, PER_KIND, RANDOM_URDFS, plan_negatives

    meshes = load_cache(cache, plan_negatives())
    cs, ss = [], []
    for mv in meshes:
        sets = mv.sets[::NEG_VIEW_STEP].astype(np.float64)
        cs.append(sets.mean(axis=1))
        ss.append(sets.std(axis=1))
    refs = ReferenceViews(np.concatenate(cs).astype(np.float32),
                          np.concatenate(ss).astype(np.float32))  # fmt: skip
    refs.save(model_dir / NEG_FILE)
    entry = {
        "file": NEG_FILE,
        "sha256": hashlib.sha256((model_dir / NEG_FILE).read_bytes()).hexdigest(),
        "views": len(refs),
        "meshes_with_views": sum(1 for mv in meshes if mv.esf.shape[0]),
        "sources": {
            "pybullet_data random_urdfs": f"{RANDOM_URDFS.start:03d}-{RANDOM_URDFS.stop - 1:03d} "
            "(zlib licence)",
            "procedural (edge_server/training/negatives.py)": f"{PER_KIND} each of {list(KINDS)}",
        },
        "views_per_mesh": f"every {NEG_VIEW_STEP}nd of the 16 planar evaluation viewpoints",
    }
    card_path = model_dir / "model_card.json"
    card = json.loads(card_path.read_text())
    card.setdefault("openset", {})["negatives"] = entry
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return entry


def write_calibration(model_dir: Path, scores: dict[str, Any], threshold: float,
                      cal_instances: dict[str, list[int]], n_sets: int,
                      negatives: dict[str, Any] | None) -> None:  # fmt: skip
    """openset.npz (per-view calibration scores) and the model card's `openset` section."""
    from edge_server.eval.openset import ALPHA
    from edge_server.recognition.openset import FILE

    card_path = model_dir / "model_card.json"
    card = json.loads(card_path.read_text())
    np.savez_compressed(model_dir / FILE, classes=np.array(card["classes"]), **scores)
    digest = hashlib.sha256((model_dir / FILE).read_bytes()).hexdigest()
    card["openset"] = {
        "file": FILE,
        "sha256": digest,
        "method": "conformal p-values fused over views (edge_server/recognition/openset.py): "
        "per view p = min(p_shape, p_voter); shape score = novelty (matcher Eq. 1 distance to "
        "the nearest training view of the voter's class) / distance to the nearest non-known "
        "reference view (the matcher's other-class views and the negatives); voter score = "
        "minus the smallest pairwise SVM decision of the class; both p pooled over the "
        "calibration views of all known classes; fused confidence = sum of p over the views "
        "naming the winning label / number of views, 0 if fewer than half name it",
        "score": "ratio" if negatives else "novelty",
        "voter": True,
        "threshold": threshold,
        "threshold_rule": f"alpha = {ALPHA}: the fused confidence below which {ALPHA:.0%} of the "
        "calibration instances' four-view sets fall (leave-one-instance-out p-values)",
        "calibration": {
            "instances": cal_instances,
            "views": int(scores["score"].size),
            "four_view_sets": n_sets,
            "rendering": "16 planar viewpoints, 1.3 m, camera 1.1 m; agent.perception.segment",
            "disjoint_from": "training instances and held-out instances (model card data.split)",
        },
        "default_psi": "openset",
        "command": "robocloud eval openset --calibrate",
    }
    if negatives:
        card["openset"]["negatives"] = negatives
    card_path.write_text(json.dumps(card, indent=2) + "\n")


def run(args: argparse.Namespace) -> int:
    from edge_server.eval import openset as ev
    from edge_server.eval.openset_data import build_cache, load_cache, plan
    from edge_server.eval.openset_universe import SOURCES
    from edge_server.recognition import Recognizer
    from edge_server.training.negatives import plan_negatives

    jobs = plan()
    build_cache(args.cache, workers=args.workers, jobs=jobs + plan_negatives())
    meshes = load_cache(args.cache, jobs)
    negatives = write_negatives(args.model_dir, args.cache) if args.calibrate else None
    rec = Recognizer.from_model_dir(args.model_dir)
    answers = ev.answer_meshes(rec, meshes)
    cal_meshes = [a for a in answers if a.views.job.group == "calibration"]
    scores = ev.calibration_scores(rec, cal_meshes)
    thr, cal, conformal, cal_nov = ev.choose_thresholds(rec, cal_meshes, scores)
    cal_instances: dict[str, list[int]] = {}
    for a in cal_meshes:
        cal_instances.setdefault(a.views.job.cls, []).append(a.views.job.instance)
    n_cal_sets = sum(1 for a in cal_meshes for rows in ev.view_sets(a) if rows)
    if args.calibrate:
        write_calibration(args.model_dir, scores, thr["openset"], cal_instances, n_cal_sets,
                          negatives)  # fmt: skip
    m = ev.Methods(rec, cal, conformal, thr, cal_nov)
    result = ev.evaluate(rec, answers, m)
    held = [a for a in answers if a.views.job.group == "held_out"]
    unf = [a for a in answers if a.views.job.group == "unfamiliar"]
    out: dict[str, Any] = {
        "default": ev.DEFAULT,
        "methods": result["methods"],
        "families": result["families"],
        "sources": [dict(key=k, **v) for k, v in SOURCES.items()],
        "calibration": {
            "instances": cal_instances,
            "four_view_sets": n_cal_sets,
            "alpha": ev.ALPHA,
            "thresholds": thr,
        },
        "sets": {
            "held_out_known": sum(len(ev.view_sets(a)) for a in held),
            "unfamiliar": sum(1 for a in unf for rows in ev.view_sets(a) if rows),
            "unfamiliar_without_views": sum(1 for a in unf for r in ev.view_sets(a) if not r),
            "unfamiliar_families": len(result["families"]),
            "views_missed": {
                g: sum(len(a.views.misses) for a in answers if a.views.job.group == g)
                for g in ("calibration", "held_out", "unfamiliar")
            },
        },
    }
    if args.docs is not None:
        from edge_server.eval.openset_plots import plot_risk_coverage

        args.docs.mkdir(parents=True, exist_ok=True)
        (args.docs / "openset.json").write_text(json.dumps(out, indent=1) + "\n")
        plot_risk_coverage(result["curves"], out["methods"], args.docs / "risk_coverage.png")
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{'method':10} {'unfam flagged':>13} {'known acc':>9} {'known->cloud':>12} {'AURC':>6}")
    for name, r in out["methods"].items():
        print(f"{name:10} {r['unfamiliar_flagged']:13.3f} {r['known_accuracy']:9.3f} "
              f"{r['known_to_cloud']:12.3f} {r['aurc']:6.3f}")  # fmt: skip
    print(f"default: {ev.DEFAULT}; sets: {out['sets']}")
    return 0
