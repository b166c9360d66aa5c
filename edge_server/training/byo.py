"""Bring your own classes: the pipeline behind `robocloud train --meshes` and `robocloud label`.

    sources (meshes' cached views | a log's views | learned exemplars)
      → incremental.train (merge, SVC refit, held-out check, calibration)
      → write the model into OUT.versions/.tmp-vNNNN (ONNX voter, matcher, open-set, card,
        descriptors.npz) → held-out gate → atomic swap of OUT (install.py)

A label the knowledge loop already learned from the public cloud (`--knowledge DB`, the edge's
store) is **merged**: the accepted exemplars of that label are added as training views of the
class (source kind "knowledge"), next to the meshes. The class is then a mission class: the
guards refuse to learn it again from the public cloud and the retrainer stops treating it as
learned (its refit starts from the new base). The store is only read.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import TrainingError
from edge_server.training import install
from edge_server.training.base_model import FILE as DESCRIPTORS
from edge_server.training.base_model import Base, load_base, save_descriptors
from edge_server.training.incremental import Candidate, SourceViews, train

log = logging.getLogger(__name__)


def sources_from_meshes(
    root: Path, cache: Path, units: str | None, n_train: int, workers: int
) -> list[SourceViews]:
    """Scan, check, render (cached) and describe every mesh of every class folder."""
    from edge_server.training.user_classes import scan
    from edge_server.training.view_cache import views_for

    items = scan(root, units)
    mvs = views_for(items, cache, n_train=n_train, workers=workers)
    bad = [f"{mv.item.path}: renders no valid view (no training view survives the agent's "
           "segmentation; too thin, too flat or hidden by the floor?)"
           for mv in mvs if not np.any(mv.split == 0)]  # fmt: skip
    if bad:
        raise TrainingError("\n".join(bad))
    out = []
    for mv in mvs:
        tr, pl = mv.split == 0, mv.split == 1
        esf, sets = mv.esf(), mv.sets()
        inst = mv.item.spec.instances[mv.item.instance]
        out.append(SourceViews(
            mv.item.label, "meshes", f"mesh:{mv.item.key}",
            f"{mv.item.path} (sha256 {mv.item.sha256[:12]}, scale {inst.scale}, stretch "
            f"{list(inst.stretch)}, {mv.misses} views not segmented)",
            sets[tr], esf[tr], mv.view[tr], sets[pl], esf[pl], mv.view[pl],
        ))  # fmt: skip
    return out


def sources_from_knowledge(db: Path, labels: set[str], base_dir: Path) -> list[SourceViews]:
    """Accepted exemplars of `labels` in the edge's knowledge store, one source per exemplar."""
    from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig
    from edge_server.recognition.recognizer import Recognizer

    if not db.is_file():
        raise TrainingError(f"{db}: no knowledge store there")
    kb = KnowledgeBase.open(db, KnowledgeConfig(), recognizer=Recognizer.from_model_dir(base_dir))
    try:
        out = []
        for e in kb.accepted():
            if e.label not in labels or not e.views:
                continue
            sets = np.stack([v.descriptors for v in e.views]).astype(np.float32)
            cent = sets.mean(axis=1)
            esf = cent / np.clip(cent.sum(axis=1, keepdims=True), 1e-12, None)
            out.append(SourceViews(
                e.label, "knowledge", f"knowledge:{db.resolve()}#{e.exemplar_id}",
                f"learned from {e.service} (request {e.request_id}, robot {e.robot_id})",
                sets, esf.astype(np.float32), np.arange(len(e.views)), matcher_all=True,
            ))  # fmt: skip
        return out
    finally:
        kb.close()


def _classes_info(b: Base, report: dict[str, Any], prev: dict[str, Any]) -> dict[str, Any]:
    info: dict[str, Any] = {}
    for c in b.classes:
        srcs = [s for s in b.sources if s["label"] == c]
        kinds = dict(Counter(s["kind"] for s in srcs))
        acc = report["per_class"].get(c)
        entry = {"sources": kinds, "detail": [s["detail"] for s in srcs][:20]}
        if acc is not None:
            entry["held_out"] = {k: v for k, v in acc.items() if k != "before"}
        elif c in prev and "held_out" in prev[c]:
            entry["held_out"] = prev[c]["held_out"]
        info[c] = entry
    return info


def write_model(cand: Candidate, out_dir: Path, base_dir: Path, info: dict[str, Any]) -> None:
    """voter.onnx, matcher.npz, voter_check.npz, openset.npz, descriptors.npz, model_card.json."""
    from edge_server.recognition.matcher import ViewMatcher
    from edge_server.recognition.openset import FILE as OPENSET
    from edge_server.training.export import write_model_dir

    b, card0 = cand.base, cand.base.card
    classes = tuple(b.classes)
    matcher = ViewMatcher(b.m_cent, b.m_std, b.m_label, classes, float(card0["matcher"]["R"]))
    prev = card0.get("classes_info", {})
    extra = {
        "classes_info": _classes_info(b, cand.report, prev),
        "incremental": {**info, **{k: v for k, v in cand.report.items() if k != "per_class"},
                        "base": str(base_dir)},
        "data": card0.get("data", {}),
        "selection": {"C": cand.report["C"], "gamma": cand.report["gamma"],
                      "note": "the base model's C and gamma (no new selection)"},
    }  # fmt: skip
    card = write_model_dir(
        out_dir, cand.svc, matcher, classes, b.other, int(card0["esf"]["seed"]),
        (b.ho_feat, b.ho_label), extra,
    )  # fmt: skip
    np.savez_compressed(out_dir / OPENSET, classes=np.array(classes), score=b.cal_score,
                        novelty=np.asarray(b.cal_novelty), voter_score=np.asarray(b.cal_voter),
                        label=b.cal_label.astype(np.int16),
                        instance=b.cal_source.astype(np.int32))  # fmt: skip
    neg = (card0["openset"].get("negatives") or {}).get("file")
    if neg:  # the open-set negatives are class-free reference views: carried over as they are
        shutil.copyfile(base_dir / str(neg), out_dir / str(neg))
    sec = dict(card0["openset"])
    sec["sha256"] = hashlib.sha256((out_dir / OPENSET).read_bytes()).hexdigest()
    sec["calibration"] = {
        **sec.get("calibration", {}),
        "views": int(b.cal_score.size),
        "incremental": "new classes' views added with leave-one-mesh-out novelties "
        "(one source: leave-one-view-out); the threshold is the base card's",
    }
    card["openset"] = sec
    (out_dir / "model_card.json").write_text(json.dumps(card, indent=2) + "\n")
    save_descriptors(out_dir / DESCRIPTORS, b)


def run(
    base_dir: Path, out: Path, sources: list[SourceViews], replace: bool, tolerance: float,
    force: bool, command: str,
) -> dict[str, Any]:  # fmt: skip
    """Train, write, check and (if the check passes or `force`) swap OUT; returns the report."""
    from edge_server.recognition.recognizer import Recognizer

    t0 = time.time()
    install.check_target(out)
    base = load_base(base_dir)
    base_rec = Recognizer.from_model_dir(base_dir)
    cand = train(base, base_rec.voter, sources, replace=replace, negatives=base_rec.negatives)
    number, tmp = install.new_candidate(out)
    write_model(cand, tmp, base_dir, {"command": command})
    Recognizer.from_model_dir(tmp)  # loads: ONNX, matcher, card
    old = cand.report["old_classes_accuracy"]
    ok = bool(old["after"] >= old["before"] - tolerance)
    report = {
        "version": number, "swapped": ok or force, "tolerance": tolerance,
        "old_classes_accuracy": old, "classes": cand.report["classes"],
        "per_class": cand.report["per_class"], "seconds": round(time.time() - t0, 1),
    }  # fmt: skip
    final = install.commit(out, number, tmp, ok or force, report)
    report["path"] = str(final)
    if not ok and not force:
        raise TrainingError(
            f"candidate {final} rejected: old classes' held-out accuracy {old['after']:.3f} < "
            f"{old['before']:.3f} - tolerance {tolerance} ({old['views']} views); {out} is "
            "unchanged (--force to swap it in anyway)"
        )
    return report
