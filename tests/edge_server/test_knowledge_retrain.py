"""Background retraining with a tiny real model: ONNX export, held-out check, swap, rollback."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from edge_server.errors import KnowledgeError
from edge_server.knowledge.learner import KnowledgeBase, KnowledgeConfig
from edge_server.knowledge.retrain import RetrainConfig, Retrainer
from edge_server.knowledge.store import KnowledgeStore
from edge_server.recognition import Recognizer
from edge_server.recognition.onnx_voter import voter_features
from tests.edge_server import knowledge_support as ks


def make(tmp_path: Path) -> KnowledgeBase:
    kb = KnowledgeBase(
        KnowledgeStore(tmp_path / "kb.sqlite"), KnowledgeConfig(), ks.KNOWN, ks.matcher(), "other"
    )
    return kb


def teach(kb: KnowledgeBase, kind: str, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        kb.teach(kind, "google", 0.9, ks.views(kind, 500 + i), "r", f"{kind}{i}", 0.0)


def base_held_out() -> tuple[np.ndarray, list[str]]:
    sets, labels = ks.training()
    return sets.mean(axis=1), [ks.KNOWN[int(i)] for i in labels]


def test_retrain_swaps_in_a_model_that_knows_the_learned_label(tmp_path: Path) -> None:
    kb = make(tmp_path)
    teach(kb, "torus", 3)
    rt = Retrainer(kb, ks.model_dir(), tmp_path / "models",
                   RetrainConfig(tolerance=0.05), held_out=base_held_out())  # fmt: skip
    assert rt.current_dir == ks.model_dir() and rt.due()
    seen: list[Path] = []
    rt.subscribe(seen.append)
    rep = rt.retrain_now()
    assert rep["swapped"], rep
    assert rep["known_accuracy_candidate"] >= rep["known_accuracy_active"] - 0.05
    assert rt.current_dir.name == "m0001" and seen == [rt.current_dir]
    link = tmp_path / "models" / "current"
    assert link.is_symlink() and link.resolve() == rt.current_dir.resolve()
    rec = Recognizer.from_model_dir(link)
    assert rec.classes[-1] == "torus" and "torus" not in ks.KNOWN
    esf = np.stack([s.mean(axis=0) for s in ks.views("torus", 400)])
    won = [rec.classes[int(w)] for w in rec.voter.vote(voter_features(esf)).winner]
    assert won.count("torus") >= 3, won
    assert not rt.due()
    models = kb.store.models()
    assert len(models) == 1 and models[0]["active"] and models[0]["report"]["swapped"]
    kb.close()


def test_a_candidate_worse_on_known_classes_is_not_swapped(tmp_path: Path) -> None:
    kb = make(tmp_path)
    teach(kb, "torus", 3)
    base = Recognizer.from_model_dir(ks.model_dir())
    # held-out views the active model gets right by construction: torus views under the known
    # label the base model gives them; the candidate calls them torus, i.e. wrong
    esf = np.stack([s.mean(axis=0) for i in range(3) for s in ks.views("torus", 500 + i)])
    names = [base.classes[int(w)] for w in base.voter.vote(voter_features(esf)).winner]
    rt = Retrainer(kb, ks.model_dir(), tmp_path / "models", held_out=(esf, names))
    rep = rt.retrain_now()
    assert not rep["swapped"] and rep["known_accuracy_active"] == 1.0
    assert rep["known_accuracy_candidate"] < 1.0
    assert rt.current_dir == ks.model_dir()
    assert (tmp_path / "models" / "rejected-m0001").is_dir()
    assert not (tmp_path / "models" / "current").exists()
    assert [m["active"] for m in kb.store.models()] == [False]
    kb.close()


def test_rollback_and_persistence(tmp_path: Path) -> None:
    kb = make(tmp_path)
    teach(kb, "torus", 3)
    cfg = RetrainConfig(tolerance=0.05)
    rt = Retrainer(kb, ks.model_dir(), tmp_path / "models", cfg, held_out=base_held_out())
    assert rt.retrain_now()["swapped"]
    teach(kb, "cone", 3)
    assert rt.retrain_now()["swapped"]
    assert rt.current_dir.name == "m0002" and "cone" in rt.current.classes
    # a restart finds the active model
    rt2 = Retrainer(kb, ks.model_dir(), tmp_path / "models", cfg, held_out=base_held_out())
    assert rt2.current_dir.name == "m0002"
    out = rt2.rollback()
    assert Path(out["active"]).name == "m0001" and "cone" not in rt2.current.classes
    assert (tmp_path / "models" / "current").resolve().name == "m0001"
    out = rt2.rollback()
    assert Path(out["active"]) == ks.model_dir() and out["model"] is None
    assert not (tmp_path / "models" / "current").exists()
    with pytest.raises(KnowledgeError):
        rt2.rollback()
    first = kb.store.models()[1]["version"]
    assert Path(rt2.rollback(first)["active"]).name == "m0002"
    with pytest.raises(KnowledgeError):
        rt2.rollback(99999)
    # the symlink is repaired from the store (as after a crash between commit and symlink)
    (tmp_path / "models" / "current").unlink()
    rt3 = Retrainer(kb, ks.model_dir(), tmp_path / "models", cfg, held_out=base_held_out())
    assert rt3.current_dir.name == "m0002"
    assert (tmp_path / "models" / "current").resolve().name == "m0002"
    assert "rollback" in [e["kind"] for e in kb.store.events()]
    kb.close()


def test_background_thread_retrains_on_the_size_trigger(tmp_path: Path) -> None:
    kb = make(tmp_path)
    cfg = RetrainConfig(min_new_exemplars=2, check_every_s=0.05, tolerance=0.05)
    rt = Retrainer(kb, ks.model_dir(), tmp_path / "models", cfg, held_out=base_held_out()).start()
    try:
        teach(kb, "torus", 3)
        deadline = time.monotonic() + 60
        while not kb.store.models() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert kb.store.models(), "the background retrainer never ran"
    finally:
        rt.stop()
    assert rt.current_dir.name == "m0001"
    kb.close()


def test_config_is_validated() -> None:
    with pytest.raises(KnowledgeError):
        RetrainConfig(min_new_exemplars=0)
    with pytest.raises(KnowledgeError):
        RetrainConfig(tolerance=2.0)


def test_a_replaced_base_model_retires_the_active_retrained_one(tmp_path: Path) -> None:
    """`robocloud train --meshes` re-points the base (model link) at a model with more classes:
    the retrained model fitted on the old base must not stay active at the next start."""
    from edge_server.training.export import fit_matcher, fit_voter, write_model_dir

    kb = make(tmp_path)
    teach(kb, "torus", 3)
    rt = Retrainer(kb, ks.model_dir(), tmp_path / "models",
                   RetrainConfig(tolerance=0.05), held_out=base_held_out())  # fmt: skip
    assert rt.retrain_now()["swapped"] and rt.current_dir.name == "m0001"
    sets, labels = ks.training()
    extra = np.stack(ks.views("cone", 900))
    classes = (*ks.KNOWN, "cone")
    all_sets = np.concatenate([sets, extra])
    y = np.concatenate([labels, np.full(len(extra), len(ks.KNOWN))])
    esf = all_sets.mean(axis=1)
    new_base = tmp_path / "new_base"
    write_model_dir(new_base, fit_voter(esf, y, 10.0, "scale"), fit_matcher(all_sets, y, classes,
                    0.0), classes, "other", 0, (voter_features(esf), y), {})  # fmt: skip
    rt2 = Retrainer(kb, new_base, tmp_path / "models", RetrainConfig(tolerance=0.05),
                    held_out=base_held_out())  # fmt: skip
    assert rt2.current_dir == new_base and rt2.current is rt2.base
    assert not (tmp_path / "models" / "current").is_symlink()
    assert not any(m["active"] for m in kb.store.models())
    assert rt2.due()  # the learned label is refitted on the new base
    rep = rt2.retrain_now()
    assert rep["swapped"] and rep["classes"] == [*classes, "torus"], rep
    assert rep["base_voter_sha256"] == rt2.base.card.raw["voter"]["sha256"]
    kb.close()
