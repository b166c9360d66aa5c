"""The learning evaluation's simulated decision path (see eval_learning.py for the setup).

`Mission`: the mission model's voter + fusion over precomputed ESF sets, and the simulated
public cloud (the simulator's own recogniser on the crop, its latency model, poisoning).
`run_sequence`: one encounter sequence with the loop on or off, in a fresh knowledge store.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.knowledge.encounters import Encounter
from edge_server.knowledge.guards import GuardConfig
from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig

UNFAMILIAR = ("teddy", "bunny")


@dataclass(frozen=True)
class Step:
    """One encounter's outcome."""

    cls: str
    label: str
    source: str  # mission | learned | public
    latency_ms: float
    cloud: bool
    doubtful: bool = True


class Mission:
    """The mission model's voter + fusion over precomputed ESF sets, and the public cloud.
    psi: the gate's local confidence as the daemon's `work.psi` — "openset" (the default: the
    model card's open-set confidence and threshold, `edge_server.recognition.openset`) or
    "votes" (the paper's Ψ with Ψthr from the card)."""

    def __init__(
        self, model_dir: Path, doubt_on_disagreement: bool = False, psi: str = "openset"
    ) -> None:
        from edge_server.cloud.simulator.model import LatencyModel
        from edge_server.cloud.simulator.recogniser import OnnxCropRecogniser
        from edge_server.cloud.synonyms import SynonymTable
        from edge_server.recognition import Recognizer
        from edge_server.recognition.openset import Confidence

        self.rec = Recognizer.from_model_dir(model_dir)
        self.conf = Confidence.from_model_dir(model_dir, psi) if psi == "openset" else None
        self.rec_dir = model_dir
        self.cloud = OnnxCropRecogniser()
        self.synonyms = SynonymTable()
        self.latency = LatencyModel()
        self._cache: dict[bytes, np.ndarray] = {}
        self.doubt_on_disagreement = doubt_on_disagreement
        names = self.cloud.public_names
        known = set(self.rec.classes)
        #: public names that do not map to a mission class (a wrong one of these is learnable)
        self.confusable = [
            i for i, t in enumerate(names) if (self.synonyms.lookup(t) or t.lower()) not in known
        ]

    def local(self, e: Encounter) -> tuple[str, float, int, bool, float]:
        """(label, Ψ, winning view, doubtful, ms) of the mission voter fused over the views."""
        from edge_server.recognition.fusion import ViewAnswer, fuse
        from edge_server.recognition.onnx_voter import voter_features

        t0 = time.perf_counter()
        v = self.rec.voter.vote(voter_features(e.sets.mean(axis=1)))
        answers = []
        for i in range(e.sets.shape[0]):
            nov, ref = self._novelty(e.sets[i], int(v.winner[i]))
            dm = float(v.min_decision[i]) if v.min_decision is not None else 0.0
            answers.append(ViewAnswer(
                self.rec.classes[int(v.winner[i])], float(v.psi[i]),
                tuple(int(x) for x in v.votes[i]), float(v.margin[i]), e.n_points[i], i,
                decision_margin=dm, novelty=nov, ref_distance=ref,
            ))  # fmt: skip
        if self.conf is not None:  # the daemon's default: open-set confidence, card's Ψthr
            f = self.conf.fuse(answers)
            doubtful = f.label == self.rec.other_class or f.psi < self.conf.threshold
            ms = (time.perf_counter() - t0) * 1e3 + e.esf_ms * e.sets.shape[0]
            return f.label, f.psi, f.winning_view, doubtful, ms
        f = fuse(answers)
        ms = (time.perf_counter() - t0) * 1e3 + e.esf_ms * e.sets.shape[0]
        doubtful = self.rec.is_doubtful(f)
        if self.doubt_on_disagreement:  # what-if: fewer than half the views agree with the winner
            doubtful = doubtful or 2 * sum(a.label == f.label for a in answers) < len(answers)
        return f.label, f.psi, f.winning_view, doubtful, ms

    def _novelty(self, sets: np.ndarray, w: int) -> tuple[float, float]:
        """(novelty, ref_distance) of one view, as `Recognizer.classify_view` fills them."""
        rec = self.rec
        if self.conf is None or rec.matcher is None:
            return math.nan, math.nan
        dist = rec.matcher.class_distances(sets)
        ref = math.nan
        if rec.negatives is not None:
            k_other = rec.classes.index(rec.other_class)
            ref = min(float(dist[k_other]), rec.negatives.min_distance(sets))
        return float(dist[w]), ref

    def public(
        self, crop: bytes, rng: np.random.Generator, poison: float, mode: str = "uniform"
    ) -> tuple[str, float]:
        """(mapped label, score) of the simulated public cloud for a crop. Poisoning is the
        simulator's own `wrong_label` fault (probability `poison`): the top name is replaced
        by one drawn uniformly from the other public names ("uniform") or only from names that
        do not map to a mission class ("confusable": the known-class guard cannot refuse them),
        with the same score."""
        from edge_server.cloud.simulator.model import wrong_label

        if crop not in self._cache:
            from edge_server.cloud.simulator.recogniser import decode_image

            self._cache[crop] = self.cloud.predict(decode_image(crop))
        p = self._cache[crop]
        names = self.cloud.public_names
        ranked = tuple((names[i], float(p[i])) for i in np.argsort(-p))
        if rng.random() < poison:
            pool = names if mode == "uniform" else [names[i] for i in self.confusable]
            ranked = wrong_label(ranked, rng, pool)
        text, score = ranked[0]
        return self.synonyms.lookup(text) or text.lower(), score


def run_sequence(
    m: Mission, seq: list[Encounter], loop: bool, poison: float, seed: int, service: str,
    guards: GuardConfig, mode: str = "uniform", retrain: Path | None = None, audit_every: int = 0,
    lookup: tuple[float, float] | None = None,
) -> tuple[list[Step], dict[str, Any]]:  # fmt: skip
    """One encounter sequence through the decision path; returns steps and the store's state.
    lookup: (min_view_share, min_psi) for the KnowledgeConfig (None: its defaults)."""
    rng = np.random.default_rng(seed)
    steps: list[Step] = []
    with tempfile.TemporaryDirectory() as tmp:
        kb = KnowledgeBase.open(
            Path(tmp) / "kb.sqlite",
            KnowledgeConfig(
                guards=guards,
                synchronous="NORMAL",
                audit_every=audit_every,
                min_view_share=lookup[0] if lookup else KnowledgeConfig.min_view_share,
                min_psi=lookup[1] if lookup else KnowledgeConfig.min_psi,
            ),
            m.rec,
        )
        for i, e in enumerate(seq):
            label, _psi, win, doubtful, ms = m.local(e)
            draw_lat = float(m.latency.sample(rng, 12.0)[0]) * 1e3  # same draws on and off
            draw = m.public(e.crops[win], rng, poison, mode)
            if not doubtful:
                steps.append(Step(e.cls, label, "mission", ms, False, False))
                continue
            if loop:
                t0 = time.perf_counter()
                hit = kb.lookup(list(e.sets))
                ms += (time.perf_counter() - t0) * 1e3
                if hit is not None:
                    # an audit asks the cloud in the background: counted as a call, not waited for
                    steps.append(Step(e.cls, hit.label, "learned", ms, hit.audit))
                    if hit.audit:
                        kb.teach(draw[0], service, draw[1] if service == "google" else None,
                                 list(e.sets), "eval", f"run{seed}-{i}", float(i))  # fmt: skip
                    continue
            pub_label, score = draw
            steps.append(Step(e.cls, pub_label, "public", ms + draw_lat, True))
            if loop:
                kb.teach(pub_label, service, score if service == "google" else None,
                         list(e.sets), "eval", f"run{seed}-{i}", float(i))  # fmt: skip
        truth = {f"run{seed}-{i}": e.cls for i, e in enumerate(seq)}
        acc = kb.accepted()
        state = {
            "accepted": len(acc),
            "wrong_accepted": sum(truth[r.request_id] != r.label for r in acc),
            "labels": kb.label_status(),
        }
        known = [e for e in seq if e.cls not in UNFAMILIAR]
        state["known_after"] = _known_pass(m, kb, known)
        if retrain is not None:
            state["retrain"] = _retrain(m, kb, seq, Path(tmp), retrain)
        kb.close()
    return steps, state


def _known_pass(m: Mission, kb: KnowledgeBase, known: list[Encounter]) -> list[bool]:
    """Known-class objects through the final store (no cloud): does learned knowledge steal
    any? Doubtful ones fall back to the mission label (the cloud is not asked here)."""
    out = []
    for e in known:
        label, _psi, _win, doubtful, _ms = m.local(e)
        hit = kb.lookup(list(e.sets)) if doubtful else None
        out.append((hit.label if hit else label) == e.cls)
    return out


def _retrain(
    m: Mission, kb: KnowledgeBase, seq: list[Encounter], tmp: Path, held_out: Path
) -> dict[str, Any]:
    """Retrain the voter on the final store, check it on the data set's held-out views of the
    known classes, and measure the swapped-in voter on this sequence's objects (per view)."""
    from edge_server.knowledge.retrain import RetrainConfig, Retrainer, held_out_from_dataset
    from edge_server.recognition.onnx_voter import voter_features

    ho = held_out_from_dataset(held_out) if held_out.is_file() else None
    train = held_out.with_name("train.npz")
    base = held_out_from_dataset(train, sets=True) if train.is_file() else None
    rt = Retrainer(kb, m.rec_dir, tmp / "models", RetrainConfig(), held_out=ho, base_train=base)
    rep = rt.retrain_now()
    for name, rec in (("base", m.rec), ("active", rt.current)):
        per: dict[str, list[bool]] = {"unfamiliar": [], "known": []}
        for e in seq:
            won = rec.voter.vote(voter_features(e.sets.mean(axis=1))).winner
            key = "unfamiliar" if e.cls in UNFAMILIAR else "known"
            per[key].extend(rec.classes[int(w)] == e.cls for w in won)
        rep[f"view_accuracy_{name}_model"] = {k: float(np.mean(v)) for k, v in per.items() if v}
    rep["held_out"] = str(held_out) if ho is not None else "voter_check.npz"
    rep["base_train"] = str(train) if base is not None else "base matcher views"
    return rep
