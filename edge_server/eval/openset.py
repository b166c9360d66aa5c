"""The open-set evaluation: which local confidence sends unfamiliar objects to the public cloud?

Views come from `openset_data` (calibration, held-out known, unfamiliar families; cached). Every
view goes through the shipped recogniser's parts (ONNX voter, view matcher) once; each method
then turns four-view sets into a label, a confidence and doubtful / not:

- `votes`: the paper's fused Ψ = votes/(K−1) (most confident view wins), Ψthr from the card;
- `agreement`: today's daemon rule — votes Ψ, and the share of views naming the label when
  fewer than half do (`work.min_view_agreement` 0.5);
- `margin`: the SVM decision margin (smallest of the winner's pairwise decisions) of the most
  confident view;
- `matcher`: the view matcher's S = 1 − d1/d2 of the most confident view, doubtful at S ≤ R;
- `conformal`: split conformal over the voter's scores (nonconformity of class k: minus k's
  smallest pairwise decision), p-values averaged over the views; confidence = top p − second p
  (a singleton prediction set at any level between them);
- `openset`: the default (`edge_server.recognition.openset`): per view the smaller of two
  pooled conformal p-values — the shape ratio (novelty / distance to the nearest non-known
  reference view: the matcher's `other` views and the negative universe of
  `edge_server.training.negatives`) and the voter's nonconformity (−the smallest pairwise
  decision of the class) — fused over the views that agree;
- `openset_novelty`: the previous session's default, novelty p-values alone (pooled);
  `openset_per_class`: novelty p-values among the chosen class's calibration views only.

Thresholds of `margin`, `conformal` and `openset` are chosen on the calibration instances only
(α = 0.05 of their four-view sets doubtful; `openset` with leave-one-instance-out p-values).
Unfamiliar objects count as flagged when doubtful or answered "other"; an accepted unfamiliar
object is an error for the risk–coverage curve.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge_server.eval.openset_data import MeshViews
from edge_server.recognition import Recognizer
from edge_server.recognition.fusion import FusedAnswer, ViewAnswer, fuse
from edge_server.recognition.onnx_voter import pair_order, voter_features
from edge_server.recognition.openset import Calibration, Confidence, fuse_openset, shape_score

ALPHA = 0.05
METHODS = ("votes", "agreement", "margin", "matcher", "conformal", "openset_per_class",
           "openset_novelty", "openset")  # fmt: skip
NOVELTY_METHODS = ("openset_novelty", "openset_per_class")
DEFAULT = "openset"


@dataclass
class MeshAnswers:
    """Per-view answers of one mesh: voter answers (with novelty), matcher answers, the voter's
    per-class conformal nonconformity (V, K)."""

    views: MeshViews
    voter: list[ViewAnswer]
    matcher: list[ViewAnswer]
    nonconf: np.ndarray


def answer_meshes(rec: Recognizer, meshes: list[MeshViews]) -> list[MeshAnswers]:
    """Run the voter and the matcher on every cached view (batched ONNX)."""
    assert rec.matcher is not None
    k = len(rec.classes)
    k_other = rec.classes.index(rec.other_class)
    pairs = pair_order(k)
    out = []
    for mv in meshes:
        if mv.esf.shape[0] == 0:
            out.append(MeshAnswers(mv, [], [], np.zeros((0, k))))
            continue
        feats = voter_features(mv.esf)
        dec = rec.voter.pairwise(feats)
        v = rec.voter.vote(feats)
        # nonconformity of class c: minus its smallest pairwise decision ("for c")
        for_c = np.full((dec.shape[0], k, k), np.inf)
        for p, (i, j) in enumerate(pairs):
            for_c[:, i, j] = dec[:, p]
            for_c[:, j, i] = -dec[:, p]
        nonconf = -for_c.min(axis=2)
        voter, matcher = [], []
        for r in range(mv.esf.shape[0]):
            dist = rec.matcher.class_distances(mv.sets[r])
            w = int(v.winner[r])
            ref = math.nan
            if rec.negatives is not None:
                ref = min(float(dist[k_other]), rec.negatives.min_distance(mv.sets[r]))
            voter.append(ViewAnswer(
                rec.classes[w], float(v.psi[r]), tuple(int(x) for x in v.votes[r]),
                float(v.margin[r]), int(mv.n_points[r]), int(mv.view[r]),
                decision_margin=float(v.min_decision[r]) if v.min_decision is not None else 0.0,
                novelty=float(dist[w]), ref_distance=ref,
            ))  # fmt: skip
            order = np.argsort(dist, kind="stable")
            d1, d2 = float(dist[order[0]]), float(dist[order[1]])
            matcher.append(ViewAnswer(
                rec.classes[int(order[0])], 1.0 - d1 / d2 if d2 > 0 else 0.0, (), d2 - d1,
                int(mv.n_points[r]), int(mv.view[r]), decision_margin=d2 - d1, novelty=d1,
            ))  # fmt: skip
        out.append(MeshAnswers(mv, voter, matcher, nonconf))
    return out


def view_sets(ma: MeshAnswers) -> list[list[int]]:
    """Row indices of the four orthogonal views for start angles 0..3 (missing views left out)."""
    idx = {int(v): r for r, v in enumerate(ma.views.view)}
    return [[idx[s + 4 * q] for q in range(4) if s + 4 * q in idx] for s in range(4)]


@dataclass(frozen=True)
class SetAnswer:
    """One method's answer for one four-view set."""

    label: str
    conf: float  # -inf for "other" and for sets without views
    doubtful: bool


def _most_confident(answers: list[ViewAnswer], key: Callable[[ViewAnswer], float]) -> ViewAnswer:
    best = answers[0]
    for a in answers[1:]:
        if key(a) > key(best):
            best = a
    return best


class Methods:
    """Every method's set answer, given the calibration-derived parts."""

    def __init__(
        self,
        rec: Recognizer,
        cal: Calibration,
        conformal: dict[int, np.ndarray],
        thresholds: dict[str, float],
        cal_novelty: Calibration | None = None,
    ) -> None:
        self.rec, self.cal, self.conformal, self.thr = rec, cal, conformal, thresholds
        self.cal_novelty = cal_novelty or cal
        self.other = rec.other_class
        self.agree = Confidence("votes", None, rec.psi_thr, 0.5)

    def conformal_p(self, nonconf: np.ndarray) -> np.ndarray:
        """(V, K) p-values (crepes, one Mondrian category per class, unsmoothed); classes
        without calibration data get 0."""
        from crepes import ConformalClassifier

        p = np.zeros_like(nonconf)
        for c, s in self.conformal.items():
            cc = ConformalClassifier().fit(s)
            p[:, c] = cc.predict_p(nonconf[:, c : c + 1], smoothing=False)[:, 0]
        return p

    def raw(self, method: str, ma: MeshAnswers, rows: list[int],
            cal: tuple[Calibration, Calibration] | None = None) -> tuple[str, float]:  # fmt: skip
        """(label, confidence) before the threshold; confidence -inf for "other"."""
        va = [ma.voter[r] for r in rows]
        if method == "votes":
            f: FusedAnswer = fuse(va)
            label, conf = f.label, f.psi
        elif method == "agreement":
            f = self.agree.fuse(va)
            label, conf = f.label, f.psi
        elif method == "margin":
            a = _most_confident(va, lambda x: x.decision_margin)
            label, conf = a.label, a.decision_margin
        elif method == "matcher":
            f = fuse([ma.matcher[r] for r in rows])
            label, conf = f.label, f.psi
        elif method == "conformal":
            p = self.conformal_p(ma.nonconf[rows]).mean(axis=0)
            order = np.argsort(-p, kind="stable")
            label, conf = self.rec.classes[int(order[0])], float(p[order[0]] - p[order[1]])
        elif method in ("openset", *NOVELTY_METHODS):
            new, nov = cal or (self.cal, self.cal_novelty)
            c = new if method == "openset" else nov
            c = dataclasses.replace(c, pooled=method != "openset_per_class")
            f = fuse_openset(va, c, 0.5)
            label, conf = f.label, f.psi
        else:
            raise ValueError(method)
        return label, (-math.inf if label == self.other else conf)

    def answer(self, method: str, ma: MeshAnswers, rows: list[int],
               cal: tuple[Calibration, Calibration] | None = None) -> SetAnswer:  # fmt: skip
        if not rows:
            return SetAnswer("unknown", -math.inf, True)
        label, conf = self.raw(method, ma, rows, cal)
        if method in ("votes", "agreement"):
            thr = self.rec.psi_thr
        elif method == "matcher":
            thr = math.nextafter(self.rec.card.matcher_r, math.inf)  # S > R counts
        else:
            thr = self.thr[method]
        return SetAnswer(label, conf, bool(label == self.other or not conf >= thr))


def calibration_scores(rec: Recognizer, cal_meshes: list[MeshAnswers]) -> dict[str, Any]:
    """Per calibration view, w.r.t. its true class: the novelty, the shape score of the default
    (the ratio novelty / reference distance when the model has negatives, else the novelty) and
    the voter's nonconformity (for openset.npz)."""
    assert rec.matcher is not None
    nov, score, voter, label, inst = [], [], [], [], []
    for ma in cal_meshes:
        k = rec.classes.index(ma.views.job.cls)
        for r in range(ma.views.esf.shape[0]):
            n = rec.matcher.class_distance(ma.views.sets[r], k)
            a = dataclasses.replace(ma.voter[r], novelty=n)
            nov.append(n)
            score.append(shape_score(a, "ratio" if rec.negatives is not None else "novelty"))
            voter.append(float(ma.nonconf[r, k]))
            label.append(k)
            inst.append(ma.views.job.instance)
    return {
        "score": np.array(score, np.float64),
        "novelty": np.array(nov, np.float64),
        "voter_score": np.array(voter, np.float64),
        "label": np.array(label, np.int16),
        "instance": np.array(inst, np.int32),
    }


def _calibrations(
    rec: Recognizer, scores: dict[str, Any], keep: np.ndarray, thr: tuple[float, float] = (0.0, 0.0)
) -> tuple[Calibration, Calibration]:
    """(default, novelty-only) calibrations from the calibration views selected by `keep`."""
    lab = scores["label"]

    def by_class(key: str) -> dict[int, np.ndarray]:
        return {int(c): np.sort(scores[key][keep & (lab == c)]) for c in np.unique(lab)}

    kind = "ratio" if rec.negatives is not None else "novelty"
    new = Calibration(rec.classes, rec.other_class, by_class("score"), thr[0], True, kind,
                      np.sort(scores["voter_score"][keep]))  # fmt: skip
    nov = Calibration(rec.classes, rec.other_class, by_class("novelty"), thr[1])
    return new, nov


def _threshold(confs: list[float], alpha: float = ALPHA) -> float:
    """The value below which at most alpha of the confidences fall (-inf counts as doubtful)."""
    s = np.sort(np.array(confs, dtype=np.float64))
    m = math.floor(alpha * s.size)
    return float(s[min(m, s.size - 1)])


def choose_thresholds(
    rec: Recognizer, cal_meshes: list[MeshAnswers], scores: dict[str, Any]
) -> tuple[dict[str, float], Calibration, dict[int, np.ndarray], Calibration]:
    """Thresholds of margin/conformal/openset* on calibration four-view sets only (the openset
    methods with leave-one-instance-out p-values: a new object's views are never among the
    calibration views). Returns the thresholds, the default's calibration, the conformal
    method's per-class scores and the novelty-only calibration."""
    k_other = rec.classes.index(rec.other_class)
    cal_all = _calibrations(rec, scores, np.ones(scores["label"].size, bool))
    conf_scores: dict[int, list[float]] = {}
    for ma in cal_meshes:
        k = rec.classes.index(ma.views.job.cls)
        conf_scores.setdefault(k, []).extend(ma.nonconf[:, k].tolist())
    conformal = {k: np.sort(np.array(v)) for k, v in conf_scores.items() if k != k_other}
    m = Methods(rec, cal_all[0], conformal, {}, cal_all[1])
    confs: dict[str, list[float]] = {m_: [] for m_ in ("margin", "conformal", "openset",
                                                      *NOVELTY_METHODS)}  # fmt: skip
    for ma in cal_meshes:
        k, inst = rec.classes.index(ma.views.job.cls), ma.views.job.instance
        keep = ~((scores["label"] == k) & (scores["instance"] == inst))
        loo = _calibrations(rec, scores, keep)
        for rows in view_sets(ma):
            if not rows:
                continue
            for meth in confs:
                confs[meth].append(m.raw(meth, ma, rows, loo)[1])
    thr = {meth: _threshold(v) for meth, v in confs.items()}
    new, nov = _calibrations(rec, scores, np.ones(scores["label"].size, bool),
                             (thr["openset"], thr["openset_novelty"]))  # fmt: skip
    return thr, new, conformal, nov


def aurc(conf: list[float], error: list[bool]) -> tuple[float, list[tuple[float, float]]]:
    """Area under the risk–coverage curve (ties in confidence: expected order), and the curve."""
    c = np.array(conf, dtype=np.float64)
    e = np.array(error, dtype=np.float64)
    order = np.argsort(-c, kind="stable")
    c, e = c[order], e[order]
    n = c.size
    risks = np.zeros(n)
    i, errs = 0, 0.0
    while i < n:
        j = i
        while j + 1 < n and c[j + 1] == c[i]:
            j += 1
        g, eg = j - i + 1, float(e[i : j + 1].sum())
        for q in range(1, g + 1):
            risks[i + q - 1] = (errs + q * eg / g) / (i + q)
        errs += eg
        i = j + 1
    cov = np.arange(1, n + 1) / n
    step = max(1, n // 200)
    curve = [(float(cov[q]), float(risks[q])) for q in range(0, n, step)] + [
        (1.0, float(risks[-1]))
    ]
    return float(risks.mean()), curve


def evaluate(rec: Recognizer, answers: list[MeshAnswers], m: Methods) -> dict[str, Any]:
    """Per-method rates, AURC and curves, per-family table (unfamiliar and held-out known)."""
    held = [a for a in answers if a.views.job.group == "held_out"]
    unf = [a for a in answers if a.views.job.group == "unfamiliar"]
    methods: dict[str, Any] = {}
    curves: dict[str, Any] = {}
    fam_rows: dict[str, dict[str, Any]] = {}
    for meth in METHODS:
        all_k = [(ma, m.answer(meth, ma, rows)) for ma in held for rows in view_sets(ma)]
        # a set without any segmented view never reaches the gate (the daemon answers it
        # "unknown" with an error code): out of the rates, counted in known_accuracy_all
        k_sets = [(ma, sa) for ma, sa in all_k if sa.label != "unknown"]
        u_sets = [(ma, m.answer(meth, ma, rows)) for ma in unf for rows in view_sets(ma) if rows]
        k_right = [sa.label == ma.views.job.cls for ma, sa in k_sets]
        conf = [sa.conf for _, sa in k_sets + u_sets]
        err = [not r for r in k_right] + [True] * len(u_sets)
        area, curve = aurc(conf, err)
        kept_wrong = [not sa.doubtful and not r for (_, sa), r in zip(k_sets, k_right, strict=True)]
        if meth in m.thr:
            thr = m.thr[meth]
        else:
            thr = rec.psi_thr if meth in ("votes", "agreement") else rec.card.matcher_r
        methods[meth] = {
            "unfamiliar_flagged": float(np.mean([sa.doubtful for _, sa in u_sets])),
            "known_accuracy": float(np.mean(k_right)),
            "known_to_cloud": float(np.mean([sa.doubtful for _, sa in k_sets])),
            "known_kept_wrong": float(np.mean(kept_wrong)),
            "known_accuracy_all": float(sum(k_right) / len(all_k)),
            "aurc": area,
            "threshold": thr,
        }
        curves[meth] = curve
        for ma, sa in u_sets:
            j = ma.views.job
            row = fam_rows.setdefault(j.cls, {"source": j.source, "sets": 0, "flagged": {},
                                              "labels": Counter(), "misses": 0})  # fmt: skip
            if meth == METHODS[0]:
                row["sets"] += 1
            row["flagged"][meth] = row["flagged"].get(meth, 0) + int(sa.doubtful)
            if meth == DEFAULT:
                row["labels"][sa.label] += 1
    for ma in unf:
        j = ma.views.job
        row = fam_rows.setdefault(j.cls, {"source": j.source, "sets": 0, "flagged": {},
                                          "labels": Counter(), "misses": 0})  # fmt: skip
        row["misses"] += len(ma.views.misses)
    families = {
        name: {
            "source": r["source"],
            "sets": r["sets"],
            "views_missed": r["misses"],
            "flagged": {k: (v / r["sets"] if r["sets"] else None) for k, v in r["flagged"].items()},
            "openset_labels": dict(r["labels"]),
        }
        for name, r in fam_rows.items()
    }
    return {"methods": methods, "curves": curves, "families": families}
