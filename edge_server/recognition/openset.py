"""Open-set confidence for the mission cloud: does the object look like anything it was trained on?

The voter's Ψ = votes/(K−1) is 1 for almost every view, right, wrong or unfamiliar. This module
gives the gate a confidence that also falls for shapes far from everything known:

- per view, the **novelty** n = the view matcher's Eq. 1 distance from the view's descriptor set
  to the nearest training view of the class the voter chose (`Recognizer.classify_view` fills
  `ViewAnswer.novelty`), and with the model's negatives (`edge_server.training.negatives`) the
  **shape ratio** n / `ViewAnswer.ref_distance` (distance to the nearest view of anything that is
  not a known class: far from the chosen class *and* near something unknown);
- turned into a **conformal p-value** on calibration views (instances of the known classes used
  neither for training nor for evaluation): p = (1 + #{calibration scores ≥ s}) / (N + 1) —
  about uniform on [0, 1] for a view of a known object, near 0 for an unusual one. `pooled`
  (the default) ranks among the calibration views of all known classes; per class (`pooled =
  False`) among that class's only. With the card's `voter` flag the view's p is the smaller of
  the shape p and the p of the voter's nonconformity (−the class's smallest pairwise SVM
  decision): doubtful when either looks unlike the calibration views;
- **fused** over the viewpoint set: the label is the paper's (the most confident view's, as
  `fusion.fuse`), the confidence the sum of the p-values of the views naming that label divided
  by the number of views, and 0 when fewer than half of the views (`work.min_view_agreement`)
  name the label: one confident view cannot outvote three that disagree, and four agreeing
  views of a shape far from everything known are still doubtful (each p is small). "Other" is
  always doubtful at the gate.

The threshold, the calibration scores and how they were chosen are in the model card
(`openset` section) and `openset.npz`; `robocloud eval openset` measures it against the other
signals. `psi = "votes"` keeps the paper's fused voter Ψ with the view-agreement rule.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from edge_server.errors import ModelError
from edge_server.recognition.fusion import FusedAnswer, ViewAnswer, fuse

PsiMethod = Literal["openset", "votes"]
METHODS: tuple[str, ...] = ("openset", "votes")
OTHER_P = 0.5
FILE = "openset.npz"
SCORES = ("novelty", "ratio")


def view_agreement_psi(label: str, psi: float, labels: list[str], min_agreement: float) -> float:
    """The fused Ψ, unless too few views agree with the fused label: the voter's Ψ is 1 for almost
    every view, right or wrong, so "the most confident view wins" alone would keep one view's
    confident mistake against three views that disagree. With fewer than `min_agreement` of the
    views naming the winner, Ψ becomes that share (below any Ψthr worth using: doubtful)."""
    share = sum(x == label for x in labels) / max(len(labels), 1)
    return psi if share >= min_agreement else min(psi, share)


def _p(sorted_scores: np.ndarray, x: float) -> float:
    """Conformal p-value (1 + #{calibration scores ≥ x}) / (N + 1) (crepes' unsmoothed p)."""
    if not math.isfinite(x) or sorted_scores.size == 0:
        return 0.0
    n_ge = sorted_scores.size - int(np.searchsorted(sorted_scores, x, side="left"))
    return (1 + n_ge) / (sorted_scores.size + 1)


def shape_score(a: ViewAnswer, score: str) -> float:
    """A view's shape nonconformity: its novelty, or (`ratio`) novelty / distance to the nearest
    non-known reference view — far from the chosen class *and* close to something unknown."""
    if score == "ratio":
        if not a.ref_distance > 0:
            return math.inf if a.ref_distance == 0 else math.nan
        return a.novelty / a.ref_distance
    return a.novelty


@dataclass(frozen=True)
class Calibration:
    """Per-class sorted calibration shape scores (class index → array), the fused threshold,
    whether p-values rank among all classes' calibration views (pooled) or the class's own, the
    shape score's kind, and optionally the pooled voter nonconformity scores (−the smallest
    pairwise SVM decision for the true class): with them a view's p-value is the smaller of its
    shape p and its voter p (doubtful when either looks unlike the calibration views)."""

    classes: tuple[str, ...]
    other_class: str
    scores: dict[int, np.ndarray]
    threshold: float
    pooled: bool = True
    score: str = "novelty"
    voter_scores: np.ndarray | None = None

    def __post_init__(self) -> None:
        parts = [np.asarray(v, dtype=np.float64) for v in self.scores.values()]
        allv = np.sort(np.concatenate(parts)) if parts else np.zeros(0)
        object.__setattr__(self, "_all", allv)
        if self.score not in SCORES:
            raise ModelError(f"open-set score {self.score!r} is not one of {SCORES}")

    def p_value(self, label: str, novelty: float) -> float:
        """Conformal p-value of a view answered `label` with this shape score (0 if NaN/unknown)."""
        if label == self.other_class:
            return OTHER_P
        try:
            s = self.scores[self.classes.index(label)]
        except (ValueError, KeyError):
            return 0.0  # a label without calibration data (e.g. a learned one): no evidence
        if self.pooled:
            s = self._all  # type: ignore[attr-defined]
        return _p(s, novelty)

    def p_view(self, a: ViewAnswer) -> float:
        """The view's p-value: shape p, and the voter's p when calibrated (the smaller)."""
        p = self.p_value(a.label, shape_score(a, self.score))
        if self.voter_scores is None or a.label == self.other_class or p == 0.0:
            return p
        return min(p, _p(self.voter_scores, -a.decision_margin))

    @classmethod
    def load(cls, model_dir: Path, classes: tuple[str, ...], other: str) -> Calibration:
        """Read `openset.npz` and the card's threshold (ModelError if missing or inconsistent)."""
        card = json.loads((model_dir / "model_card.json").read_text())
        sec = card.get("openset")
        if not sec:
            raise ModelError(f"{model_dir}: model card has no 'openset' section")
        kind = str(sec.get("score", "novelty"))
        try:
            with np.load(model_dir / str(sec.get("file", FILE)), allow_pickle=False) as z:
                names = tuple(str(c) for c in z["classes"])
                score, label = z["score"].astype(np.float64), z["label"].astype(np.int64)
                voter = np.sort(z["voter_score"].astype(np.float64)) if sec.get("voter") else None
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"{model_dir}: bad open-set calibration file: {exc}") from exc
        if names != classes:
            raise ModelError(f"{model_dir}: open-set classes differ from the model card's")
        if kind == "ratio" and not (sec.get("negatives") or {}).get("file"):
            raise ModelError(f"{model_dir}: open-set score 'ratio' needs the card's negatives")
        scores = {k: np.sort(score[label == k]) for k in np.unique(label).tolist()}
        return cls(classes, other, scores, float(sec["threshold"]),
                   bool(sec.get("pooled", True)), kind, voter)  # fmt: skip


def fuse_openset(
    answers: Sequence[ViewAnswer], cal: Calibration, min_agreement: float = 0.5
) -> FusedAnswer:
    """Fuse a viewpoint set: the paper's fused label (`fusion.fuse`), and as its confidence the
    p-values of the views naming that label, summed and divided by the number of views — 0 when
    fewer than `min_agreement` of the views name it (`work.min_view_agreement`)."""
    f = fuse(answers)
    agreeing = [a for a in answers if a.label == f.label]
    total = sum(cal.p_view(a) for a in agreeing)
    conf = total / len(answers) if len(agreeing) / len(answers) >= min_agreement else 0.0
    return FusedAnswer(f.label, conf, f.winning_view, f.margin, f.n_views, f.views)


class Confidence:
    """The gate's local confidence for a fused object, by the configured method."""

    def __init__(
        self,
        method: str,
        calibration: Calibration | None,
        votes_thr: float,
        min_view_agreement: float = 0.5,
    ) -> None:
        if method not in METHODS:
            raise ModelError(f"psi method {method!r} is not one of {METHODS}")
        if method == "openset" and calibration is None:
            raise ModelError("psi = 'openset' needs the model's open-set calibration")
        self.method = method
        self.calibration = calibration
        self.votes_thr = votes_thr
        self.min_view_agreement = min_view_agreement

    @classmethod
    def from_model_dir(
        cls, model_dir: Path, method: str = "openset", min_view_agreement: float = 0.5
    ) -> Confidence:
        """Read the card (and `openset.npz` for the open-set method)."""
        try:
            card = json.loads((Path(model_dir) / "model_card.json").read_text())
            classes = tuple(str(c) for c in card["classes"])
            other = str(card["other_class"])
            votes_thr = float(card["voter"].get("psi_thr", 1.0))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ModelError(f"bad model card in {model_dir}: {exc}") from exc
        cal = Calibration.load(Path(model_dir), classes, other) if method == "openset" else None
        return cls(method, cal, votes_thr, min_view_agreement)

    @property
    def threshold(self) -> float:
        """The model card's Ψthr for this method (the gate's default)."""
        if self.method == "openset":
            assert self.calibration is not None
            return self.calibration.threshold
        return self.votes_thr

    def fuse(self, answers: Sequence[ViewAnswer]) -> FusedAnswer:
        """The fused answer; its `psi` is this method's confidence."""
        if self.method == "openset":
            assert self.calibration is not None
            return fuse_openset(answers, self.calibration, self.min_view_agreement)
        f = fuse(answers)
        psi = view_agreement_psi(f.label, f.psi, [a.label for a in answers],
                                 self.min_view_agreement)  # fmt: skip
        return FusedAnswer(f.label, psi, f.winning_view, f.margin, f.n_views, f.views)
