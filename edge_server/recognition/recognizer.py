"""The run-time API the edge daemon calls: load a model directory, classify views, fuse them.

    rec = Recognizer.from_model_dir(Path("models/recognition"))
    answers = [rec.classify_view(points, view=i) for i, points in enumerate(views)]
    fused = rec.fuse(answers)        # label, psi, winning_view, ...
    fused.psi >= rec.psi_thr and fused.label != rec.other_class  → keep the local label

A model directory holds `model_card.json` (classes, files, ESF seed, Ψthr, data, accuracy), the
ONNX voter and optionally the view matcher (.npz). Degenerate clouds raise `DescriptorError`
(a `RecognitionError`), are logged and counted; the daemon answers them with an error code.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import ModelError, RecognitionError
from edge_server.recognition.esf import N_BINS, esf, esf_set
from edge_server.recognition.fusion import FusedAnswer, ViewAnswer, fuse
from edge_server.recognition.matcher import GROUPS, ReferenceViews, ViewMatcher
from edge_server.recognition.onnx_voter import FEATURE, OnnxVoter, voter_features

log = logging.getLogger(__name__)
CARD = "model_card.json"


@dataclass(frozen=True)
class ModelCard:
    """The parts of `model_card.json` the run time needs."""

    classes: tuple[str, ...]
    other_class: str
    voter_file: str
    matcher_file: str | None
    matcher_r: float
    esf_seed: int
    psi_thr: float
    raw: dict[str, Any]

    @classmethod
    def read(cls, path: Path) -> ModelCard:
        try:
            raw = json.loads(path.read_text())
            voter = raw["voter"]
            if voter.get("feature") != FEATURE:
                raise ModelError(f"voter feature {voter.get('feature')!r} is not {FEATURE!r}")
            matcher = raw.get("matcher") or {}
            card = cls(
                classes=tuple(str(c) for c in raw["classes"]),
                other_class=str(raw["other_class"]),
                voter_file=str(voter["file"]),
                matcher_file=matcher.get("file"),
                matcher_r=float(matcher.get("R", 0.0)),
                esf_seed=int(raw["esf"]["seed"]),
                psi_thr=float(voter.get("psi_thr", 1.0)),
                raw=raw,
            )
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ModelError(f"bad model card {path}: {exc}") from exc
        if card.other_class not in card.classes or len(card.classes) < 2:
            raise ModelError(f"model card {path}: classes must include {card.other_class!r}")
        return card


class Recognizer:
    """ESF + SVM voter (+ view matcher) over a model directory; single-threaded inference."""

    def __init__(
        self,
        card: ModelCard,
        voter: OnnxVoter,
        matcher: ViewMatcher | None,
        negatives: ReferenceViews | None = None,
    ) -> None:
        if voter.k != len(card.classes):
            raise ModelError(f"voter has {voter.k} classes, the card {len(card.classes)}")
        self.card = card
        self.classes = card.classes
        self.other_class = card.other_class
        self.psi_thr = card.psi_thr
        self.voter = voter
        self.matcher = matcher
        self.negatives = negatives if matcher is not None else None
        self._other_k = card.classes.index(card.other_class)
        self.counters: Counter[str] = Counter()

    @classmethod
    def from_model_dir(cls, path: Path, with_matcher: bool = True) -> Recognizer:
        """Load `model_card.json`, the ONNX voter and (if listed and wanted) the matcher."""
        card = ModelCard.read(Path(path) / CARD)
        voter_path = Path(path) / card.voter_file
        if not voter_path.is_file():
            raise ModelError(f"voter file {voter_path} is missing")
        voter = OnnxVoter(voter_path, len(card.classes))
        matcher = None
        if with_matcher and card.matcher_file:
            matcher = ViewMatcher.load(Path(path) / card.matcher_file)
            if matcher.classes != card.classes:
                raise ModelError("matcher classes differ from the model card's")
        negatives = None
        neg = (card.raw.get("openset") or {}).get("negatives") or {}
        if matcher is not None and neg.get("file"):
            negatives = ReferenceViews.load(Path(path) / str(neg["file"]))
        return cls(card, voter, matcher, negatives)

    def warm_up(self) -> None:
        """Load (or JIT-compile) the ESF kernels and run the ONNX session once, before serving."""
        rng = np.random.default_rng(0)
        pts = rng.normal(size=(200, 3))
        esf_set(pts, seed=0, groups=GROUPS)
        self.voter.vote(voter_features(esf(pts)[None, :]))

    def _checked(self, points: np.ndarray) -> np.ndarray:
        self.counters["views"] += 1
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            self.counters["rejected"] += 1
            log.warning("recognition: view with point array of shape %s rejected", pts.shape)
            raise RecognitionError(f"a view must be an (N, 3) point array, got {pts.shape}")
        return pts

    def _descriptor(self, fn: Any, pts: np.ndarray, **kw: Any) -> np.ndarray:
        try:
            out: np.ndarray = fn(pts, seed=self.card.esf_seed, **kw)
        except RecognitionError as exc:
            self.counters["rejected"] += 1
            log.warning("recognition: view of %d points rejected: %s", pts.shape[0], exc)
            raise
        return out

    def classify_view(self, points: np.ndarray, view: int = 0) -> ViewAnswer:
        """SVM voter answer for one view: points (N, 3) in metres (any frame; ESF is invariant).

        One ESF pass gives both the voter's descriptor (the L1-normalised sum of the groups,
        identical to `esf`) and the descriptor set whose distance to the chosen class's
        training views is the answer's `novelty` (when the model has a matcher), and the
        distance to the nearest non-known view its `ref_distance` (with open-set negatives)."""
        pts = self._checked(points)
        t0 = time.perf_counter()
        raw = self._descriptor(esf_set, pts, groups=GROUPS, raw=True).astype(np.float64)
        full = raw.sum(axis=0)
        d = (full / full.sum()).astype(np.float32)
        t1 = time.perf_counter()
        v = self.voter.vote(voter_features(d[None, :]))
        w = int(v.winner[0])
        novelty = ref = math.nan
        if self.matcher is not None:
            sets = (raw / raw.sum(axis=1, keepdims=True)).astype(np.float32)
            if self.negatives is None:
                novelty = self.matcher.class_distance(sets, w)
            else:
                dist = self.matcher.class_distances(sets)
                novelty = float(dist[w])
                ref = min(float(dist[self._other_k]), self.negatives.min_distance(sets))
        t2 = time.perf_counter()
        return ViewAnswer(
            label=self.classes[w],
            psi=float(v.psi[0]),
            votes=tuple(int(x) for x in v.votes[0]),
            margin=float(v.margin[0]),
            n_points=int(pts.shape[0]),
            view=view,
            ms={"esf": (t1 - t0) * 1e3, "classifier": (t2 - t1) * 1e3},
            decision_margin=float(v.min_decision[0]) if v.min_decision is not None else 0.0,
            novelty=novelty,
            ref_distance=ref,
        )

    def match_view(self, points: np.ndarray, view: int = 0) -> ViewAnswer:
        """View-matcher answer for one view (Eq. 1–2); Ψ is S = 1 - d1/d2."""
        if self.matcher is None:
            raise ModelError("this model directory has no view matcher")
        pts = self._checked(points)
        t0 = time.perf_counter()
        s = self._descriptor(esf_set, pts, groups=GROUPS)
        t1 = time.perf_counter()
        m = self.matcher.match(s)
        t2 = time.perf_counter()
        return ViewAnswer(
            label=self.classes[m.winner],
            psi=m.psi,
            votes=(),
            margin=m.margin,
            n_points=int(pts.shape[0]),
            view=view,
            ms={"esf": (t1 - t0) * 1e3, "matcher": (t2 - t1) * 1e3},
            decision_margin=m.margin,
        )

    def fuse(self, answers: Sequence[ViewAnswer]) -> FusedAnswer:
        """Most confident view wins (ties: vote margin, then points); see `fusion.fuse`."""
        return fuse(answers)

    def is_doubtful(self, answer: ViewAnswer | FusedAnswer) -> bool:
        """The cloud phase transition's local test: Ψ < Ψthr or the other/background class."""
        return answer.psi < self.psi_thr or answer.label == self.other_class


__all__ = ["N_BINS", "ModelCard", "Recognizer"]
