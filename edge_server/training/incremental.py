"""Incremental training: a base model's descriptor cache + new classes' views → a new model.

1. merge: the base's rows (support vectors, matcher rows, held-out and calibration views) minus
   those of any source being re-trained (same key) — or, with `replace`, minus every class but
   the background class — plus the new sources' views; a label already known is merged (its
   old rows stay, the new views are added); new labels are appended after the base classes;
2. fit the one-vs-one SVC with the base card's C and γ (no new selection: the base's choice);
3. held-out check: the old classes' held-out views through the base voter and the candidate
   (the swap refuses a candidate whose old-class accuracy fell by more than the tolerance);
   a new label with ≥ 2 meshes is measured **leave-one-mesh-out** (one refit per mesh, tested
   on that mesh's 16 planar views);
4. open-set calibration: each new mesh's planar views' novelty to the label's training views
   *without that mesh* (leave-one-mesh-out), pooled with the base's calibration views; a label
   with one source (a log, one mesh) gets leave-one-view-out novelties instead (optimistic:
   the other views show the same object). Ψthr stays the base card's (its α = 0.05 rule was
   applied to the shipped calibration sets); the new label's leave-one-mesh-out four-view sets
   are reported against it.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from edge_server.errors import TrainingError
from edge_server.recognition.matcher import set_stats
from edge_server.recognition.onnx_voter import pair_order, voter_features
from edge_server.training.base_model import Base

log = logging.getLogger(__name__)
MATCHER_EVERY = 4  # as the shipped model: every 4th training view of a mesh in the matcher


@dataclass(eq=False)
class SourceViews:
    """One source of a label's views. train_sets (T, G, 640) normalised groups, train_esf
    (T, 640); planar_sets (P, G, 640) / planar_esf: the 16 planar views (meshes only);
    matcher_all: keep every training view in the matcher (few views: logs, knowledge)."""

    label: str
    kind: str
    key: str
    detail: str
    train_sets: np.ndarray
    train_esf: np.ndarray
    train_view: np.ndarray
    planar_sets: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 640), np.float32))
    planar_esf: np.ndarray = field(default_factory=lambda: np.zeros((0, 640), np.float32))
    planar_view: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    matcher_all: bool = False


@dataclass(eq=False)
class Candidate:
    svc: Any
    base: Base  # the new model's descriptor cache (same layout as the base's)
    report: dict[str, Any]


def _eq1(q_sets: np.ndarray, cent: np.ndarray, std: np.ndarray) -> np.ndarray:
    """(Q,) distance of each query set to its nearest row (Eq. 1); inf with no rows."""
    out = np.full(q_sets.shape[0], np.inf)
    if cent.shape[0] == 0:
        return out
    for i, s in enumerate(q_sets):
        c, sd = set_stats(s)
        out[i] = float((np.abs(cent - c).sum(1) + np.abs(std - sd).sum(1)).min())
    return out


def merge(base: Base, new: list[SourceViews], replace: bool) -> tuple[Base, list[int]]:
    """The merged cache without the fit; returns it and the new sources' indices in it."""
    keys = {s.key for s in new}
    keep_src = [
        i for i, s in enumerate(base.sources)
        if s["key"] not in keys and (not replace or s["label"] == base.other)
    ]  # fmt: skip
    remap = {old: k for k, old in enumerate(keep_src)}
    sources = [base.sources[i] for i in keep_src]
    pairs = zip(base.sv_label, base.sv_source, strict=True)
    labels_left = {base.classes[int(lab)] for lab, src in pairs if int(src) in remap}
    classes = [c for c in base.classes if c in labels_left or c == base.other]
    classes += sorted({s.label for s in new} - set(classes))
    if len(classes) < 3:
        raise TrainingError(
            f"a model needs at least 3 classes with {base.other!r} (got {classes}): the one-vs-one "
            "voter's ONNX export of a two-class SVC has another output layout"
        )
    cidx = {c: k for k, c in enumerate(classes)}

    def rows(label: np.ndarray, src: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = np.array([int(s) in remap for s in src], dtype=bool)
        lab = np.array([cidx[base.classes[int(x)]] for x in label[m]], dtype=np.int64)
        return m, lab, np.array([remap[int(s)] for s in src[m]], dtype=np.int64)

    sv_m, sv_l, sv_s = rows(base.sv_label, base.sv_source)
    ho_m, ho_l, ho_s = rows(base.ho_label, base.ho_source)
    mm, m_l, m_s = rows(base.m_label, base.m_source)
    cm, c_l, c_s = rows(base.cal_label, base.cal_source)
    feat, lab, src = [base.sv_feat[sv_m]], [sv_l], [sv_s]
    hf, hl, hs = [base.ho_feat[ho_m]], [ho_l], [ho_s]
    mc, ms, ml, msrc = [base.m_cent[mm]], [base.m_std[mm]], [m_l], [m_s]
    new_idx = []
    for s in new:
        k = len(sources)
        new_idx.append(k)
        sources.append({"label": s.label, "kind": s.kind, "key": s.key, "detail": s.detail,
                        "train_views": int(s.train_esf.shape[0]),
                        "planar_views": int(s.planar_esf.shape[0])})  # fmt: skip
        n = s.train_esf.shape[0]
        feat.append(voter_features(s.train_esf))
        lab.append(np.full(n, cidx[s.label]))
        src.append(np.full(n, k))
        keep = np.ones(n, bool) if s.matcher_all else (s.train_view % MATCHER_EVERY == 0)
        stats = [set_stats(x) for x in s.train_sets[keep]]
        if stats:
            mc.append(np.stack([c for c, _ in stats]).astype(np.float32))
            ms.append(np.stack([d for _, d in stats]).astype(np.float32))
            ml.append(np.full(len(stats), cidx[s.label]))
            msrc.append(np.full(len(stats), k))
        p = s.planar_esf.shape[0]
        hf.append(voter_features(s.planar_esf))
        hl.append(np.full(p, cidx[s.label]))
        hs.append(np.full(p, k))
    cat = np.concatenate
    merged = Base(
        classes, base.other, base.card, cat(feat).astype(np.float32), cat(lab), cat(src),
        cat(hf).astype(np.float32), cat(hl), cat(hs), cat(mc), cat(ms), cat(ml), cat(msrc),
        base.cal_score[cm], c_l, c_s, sources,
        np.asarray(base.cal_novelty)[cm], np.asarray(base.cal_voter)[cm],
    )  # fmt: skip
    missing = [c for c in classes if not np.any(merged.sv_label == cidx[c])]
    if missing:
        raise TrainingError(f"classes without training views: {missing}")
    return merged, new_idx


def _fit(feat: np.ndarray, label: np.ndarray, c: float, gamma: float) -> Any:
    from edge_server.recognition.voter import train_svc

    return train_svc(feat, label, c=c, gamma=gamma)


def min_decision(svc: Any, feats: np.ndarray, c: int) -> np.ndarray:
    """(N,) the smallest one-vs-one decision "for" class c (the open-set voter score is minus
    this: edge_server/recognition/openset.py)."""
    if feats.shape[0] == 0:
        return np.zeros(0)
    dec = np.asarray(svc.decision_function(feats))
    k = len(svc.classes_)
    cols = [dec[:, p] if i == c else -dec[:, p]
            for p, (i, j) in enumerate(pair_order(k)) if c in (i, j)]  # fmt: skip
    out: np.ndarray = np.min(np.stack(cols, axis=1), axis=1)
    return out


@dataclass(eq=False)
class OpenSet:
    """What the model's open-set confidence needs to score a view (card `openset` section)."""

    kind: str  # "novelty" | "ratio"
    negatives: Any  # ReferenceViews | None
    threshold: float
    voter: bool

    def ref_distance(self, m: Base, q_sets: np.ndarray) -> np.ndarray:
        """Distance to the nearest non-known reference view: the other class's matcher rows
        and the negatives (as Recognizer.classify_view)."""
        other = m.m_label == m.classes.index(m.other)
        d = _eq1(q_sets, m.m_cent[other], m.m_std[other])
        if self.negatives is not None:
            d = np.minimum(d, [self.negatives.min_distance(x) for x in q_sets])
        return d

    def score(self, novelty: np.ndarray, ref: np.ndarray) -> np.ndarray:
        if self.kind != "ratio":
            return novelty
        with np.errstate(divide="ignore", invalid="ignore"):
            out: np.ndarray = np.where(ref > 0, novelty / ref, np.inf)
        return out


def calibrate(
    m: Base, new: list[SourceViews], new_idx: list[int], svcs: dict[int, Any], osc: OpenSet
) -> None:
    """Append the new sources' calibration views to `m` (see the module doc). svcs: per source
    the voter fitted without it (leave-one-mesh-out), else the candidate itself."""
    scores, nov_all, vot_all = [m.cal_score], [np.asarray(m.cal_novelty)], [np.asarray(m.cal_voter)]
    labels, srcs = [m.cal_label], [m.cal_source]
    per_label = Counter(s.label for s in new)
    for s, k in zip(new, new_idx, strict=True):
        lab = m.classes.index(s.label)
        in_label = m.m_label == lab
        if s.planar_sets.shape[0] and per_label[s.label] >= 2:
            q, q_esf = s.planar_sets, s.planar_esf
            rows = in_label & (m.m_source != k)
            nov = _eq1(q, m.m_cent[rows], m.m_std[rows])
        else:  # one source: leave-one-view-out among its own views (planar, else training)
            q, q_esf = (s.planar_sets, s.planar_esf) if s.planar_sets.shape[0] else (
                s.train_sets, s.train_esf)  # fmt: skip
            stats = [set_stats(x) for x in q]
            cent = np.stack([c for c, _ in stats])
            std = np.stack([d for _, d in stats])
            nov = np.array([
                float((np.abs(np.delete(cent, i, 0) - cent[i]).sum(1)
                       + np.abs(np.delete(std, i, 0) - std[i]).sum(1)).min())
                if len(stats) > 1 else np.inf
                for i in range(len(stats))
            ])  # fmt: skip
        sc = osc.score(nov, osc.ref_distance(m, q))
        vot = -min_decision(svcs[k], voter_features(q_esf), lab)
        ok = np.isfinite(sc)
        scores.append(sc[ok])
        nov_all.append(nov[ok])
        vot_all.append(vot[ok])
        labels.append(np.full(int(ok.sum()), lab))
        srcs.append(np.full(int(ok.sum()), k))
    m.cal_score = np.concatenate(scores)
    m.cal_novelty = np.concatenate(nov_all)
    m.cal_voter = np.concatenate(vot_all)
    m.cal_label = np.concatenate(labels).astype(np.int64)
    m.cal_source = np.concatenate(srcs).astype(np.int64)


def _pv(pool: np.ndarray, x: float) -> float:
    if not np.isfinite(x) or pool.size == 0:
        return 0.0
    return (1 + pool.size - int(np.searchsorted(pool, x, side="left"))) / (pool.size + 1)


def _lomo_sets(
    m: Base, svc_k: Any, s: SourceViews, k: int, osc: OpenSet
) -> tuple[list[bool], list[bool]]:
    """Four-view sets of a left-out mesh: (doubtful, right) per set, p-values pooled among the
    calibration views of the other sources (shape p, and the voter's p when calibrated)."""
    lab = m.classes.index(s.label)
    feats = voter_features(s.planar_esf)
    pred = np.asarray(svc_k.predict(feats))
    keep = m.cal_source != k
    pool = np.sort(m.cal_score[keep])
    vpool = np.sort(np.asarray(m.cal_voter)[keep])
    vpool = vpool[np.isfinite(vpool)]
    ref = osc.ref_distance(m, s.planar_sets)
    p = []
    for r, w in enumerate(pred):
        if m.classes[int(w)] == m.other:
            p.append(0.5)
            continue
        rows = (m.m_label == w) & (m.m_source != k)
        n = _eq1(s.planar_sets[r : r + 1], m.m_cent[rows], m.m_std[rows])
        pr = _pv(pool, float(osc.score(n, ref[r : r + 1])[0]))
        if osc.voter and vpool.size and pr > 0:
            pr = min(pr, _pv(vpool, float(-min_decision(svc_k, feats[r : r + 1], int(w))[0])))
        p.append(pr)
    doubtful, right = [], []
    by_view = {int(v): r for r, v in enumerate(s.planar_view)}
    for start in range(4):
        rs = [by_view[start + 4 * q] for q in range(4) if start + 4 * q in by_view]
        if not rs:
            continue
        names = Counter(int(pred[r]) for r in rs)
        w, cnt = names.most_common(1)[0]
        conf = sum(p[r] for r in rs if pred[r] == w) / len(rs) if cnt / len(rs) >= 0.5 else 0.0
        doubtful.append(bool(conf < osc.threshold or m.classes[w] == m.other))
        right.append(w == lab)
    return doubtful, right


def train(
    base: Base, base_voter: Any, new: list[SourceViews], replace: bool = False,
    negatives: Any = None,
) -> Candidate:  # fmt: skip
    """Merge, fit, check (leave-one-mesh-out for new labels with ≥ 2 meshes), calibrate."""
    if not new:
        raise TrainingError("nothing to train: no new views")
    vcard = base.card["voter"]
    c, gamma = float(vcard["C"]), float(vcard["gamma"])
    sec = base.card["openset"]
    threshold = float(sec["threshold"])
    osc = OpenSet(str(sec.get("score", "novelty")), negatives, threshold, bool(sec.get("voter")))
    m, new_idx = merge(base, new, replace)
    svc = _fit(m.sv_feat, m.sv_label, c, gamma)
    # old classes: held-out views of base sources, base voter vs candidate
    old_rows = np.array([m.sources[int(s)]["key"] not in {x.key for x in new}
                         for s in m.ho_source], dtype=bool)  # fmt: skip
    names = [m.classes[int(x)] for x in m.ho_label[old_rows]]
    feats = m.ho_feat[old_rows]
    before = [base.classes[int(w)] for w in base_voter.vote(feats).winner] if len(names) else []
    after = [m.classes[int(w)] for w in svc.predict(feats)] if len(names) else []
    per_class: dict[str, dict[str, Any]] = {}
    for cls in sorted(set(names)):
        idx = [i for i, n in enumerate(names) if n == cls]
        per_class[cls] = {
            "views": len(idx),
            "before": float(np.mean([before[i] == cls for i in idx])),
            "after": float(np.mean([after[i] == cls for i in idx])),
            "method": "held-out views (single view)",
        }
    acc_before = (
        float(np.mean([b == n for b, n in zip(before, names, strict=True)])) if names else 1.0
    )
    acc_after = (
        float(np.mean([a == n for a, n in zip(after, names, strict=True)])) if names else 1.0
    )
    # new labels: leave one mesh out (a refit per mesh), then the calibration views
    mesh_src = [(s, k) for s, k in zip(new, new_idx, strict=True) if s.planar_esf.shape[0]]
    by_label = Counter(s.label for s, _ in mesh_src)
    lomo: dict[str, dict[str, Any]] = {}
    svcs: dict[int, Any] = {k: svc for k in new_idx}
    for s, k in mesh_src:
        if by_label[s.label] >= 2:
            keep = m.sv_source != k
            svcs[k] = _fit(m.sv_feat[keep], m.sv_label[keep], c, gamma)
    calibrate(m, new, new_idx, svcs, osc)
    for s, k in mesh_src:
        if by_label[s.label] < 2:
            continue
        svc_k = svcs[k]
        pred = svc_k.predict(voter_features(s.planar_esf))
        d = lomo.setdefault(s.label, {"right": 0, "views": 0, "sets": 0, "sets_right": 0,
                                      "sets_doubtful": 0, "meshes": 0})  # fmt: skip
        d["right"] += int(np.sum(pred == m.classes.index(s.label)))
        d["views"] += int(pred.size)
        d["meshes"] += 1
        doubtful, right = _lomo_sets(m, svc_k, s, k, osc)
        d["sets"] += len(right)
        d["sets_right"] += int(sum(right))
        d["sets_doubtful"] += int(sum(doubtful))
    for label, d in lomo.items():
        per_class[label] = {
            "views": d["views"], "after": d["right"] / max(d["views"], 1),
            "four_view_sets": d["sets"], "four_view_right": d["sets_right"] / max(d["sets"], 1),
            "four_view_doubtful": d["sets_doubtful"] / max(d["sets"], 1),
            "method": f"leave-one-mesh-out over {d['meshes']} meshes (single view; four-view "
            f"sets doubtful at the card's Ψthr {threshold:.4g})",
        }  # fmt: skip
    for label in {s.label for s in new} - set(lomo) - set(per_class):
        per_class[label] = {"views": 0, "after": None,
                            "method": "not measured: one source (needs two meshes to leave one "
                            "out)"}  # fmt: skip
    sv = np.asarray(svc.support_)
    out = Base(
        m.classes, m.other, base.card, m.sv_feat[sv], m.sv_label[sv], m.sv_source[sv],
        m.ho_feat, m.ho_label, m.ho_source, m.m_cent, m.m_std, m.m_label, m.m_source,
        m.cal_score, m.cal_label, m.cal_source, m.sources, m.cal_novelty, m.cal_voter,
    )  # fmt: skip
    report = {
        "classes": m.classes,
        "old_classes_accuracy": {"before": acc_before, "after": acc_after, "views": len(names)},
        "per_class": per_class,
        "train_rows": int(m.sv_label.size),
        "support_vectors": int(sv.size),
        "C": c, "gamma": gamma, "psi_thr": threshold,
    }  # fmt: skip
    log.info("fit: %d rows, %d support vectors; old classes %.3f -> %.3f on %d held-out views",
             m.sv_label.size, sv.size, acc_before, acc_after, len(names))  # fmt: skip
    return Candidate(svc, out, report)
