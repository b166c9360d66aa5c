"""A public cloud that answers wrongly for a share of requests: the guards keep wrong learned
labels rare. The rate is printed (pytest -s) and bounded; without the guards it is higher."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edge_server.cloud.simulator.model import wrong_label
from edge_server.cloud.synonyms import SynonymTable
from edge_server.knowledge.guards import GuardConfig
from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig
from edge_server.knowledge.store import KnowledgeStore
from tests.edge_server import knowledge_support as ks

#: what the poisoned cloud may say instead: known names, the other unfamiliar kind, free text
NAMES = ["box", "tin can", "soccer ball", "torus", "cone", "toy"]
POISON = 0.3
BOUND = 0.15  # measured 0.0 here (0 of 19 accepted); min_agree=1: 0.5 (4 of 8)


def run(tmp: Path, guards: GuardConfig, seed: int) -> tuple[int, int, int]:
    """(accepted exemplars, wrong ones, wrong learned answers) over 24 encounters."""
    kb = KnowledgeBase(
        KnowledgeStore(tmp / f"kb-{seed}-{guards.min_agree}.sqlite"),
        KnowledgeConfig(guards=guards, synchronous="NORMAL"), ks.KNOWN, ks.matcher(), "other",
        SynonymTable().lookup,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    truth: dict[str, str] = {}
    wrong_answers = 0
    for i in range(24):
        kind = ("torus", "cone")[int(rng.integers(2))]
        v = ks.views(kind, 600 + i)
        hit = kb.lookup(v)
        if hit is not None:
            wrong_answers += hit.label != kind
            continue
        label = kind
        if rng.random() < POISON:  # the simulator's wrong_label fault, over NAMES
            label = wrong_label(((kind, 0.9),), rng, NAMES)[0][0]
        truth[f"q{i}"] = kind
        kb.teach(label, "google", 0.9, v, "r", f"q{i}", float(i))
    acc = kb.accepted()
    wrong = sum(truth[e.request_id] != e.label for e in acc)
    kb.close()
    return len(acc), wrong, wrong_answers


def test_guards_keep_wrong_learned_labels_rare(tmp_path: Path) -> None:
    guarded = [run(tmp_path, GuardConfig(), s) for s in range(4)]
    loose = [run(tmp_path, GuardConfig(min_agree=1.0, min_score=0.0), s) for s in range(4)]
    rate = sum(w for _, w, _ in guarded) / max(1, sum(a for a, _, _ in guarded))
    rate_loose = sum(w for _, w, _ in loose) / max(1, sum(a for a, _, _ in loose))
    print(f"\nwrong learned rate at {POISON:.0%} wrong answers: guarded {rate:.3f} "
          f"(accepted {sum(a for a, _, _ in guarded)}), "
          f"min_agree=1 {rate_loose:.3f} (accepted {sum(a for a, _, _ in loose)})")  # fmt: skip
    assert sum(a for a, _, _ in guarded) >= 8  # the loop still learns
    assert rate <= BOUND
    assert rate < rate_loose
    assert sum(x for _, _, x in guarded) <= sum(x for _, _, x in loose)
