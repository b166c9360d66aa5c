"""The open-set confidence: p-values, fusion rules, the model card's threshold, the universe."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from edge_server.cloud.config import CloudConfig, GateConfig
from edge_server.cloud.synonyms import SynonymTable
from edge_server.daemon.app import gate_from_card
from edge_server.errors import ModelError
from edge_server.eval.openset import _threshold, aurc
from edge_server.eval.openset_universe import EXCLUDED, SOURCES, families
from edge_server.recognition.fusion import ViewAnswer, fuse
from edge_server.recognition.openset import (
    Calibration,
    Confidence,
    fuse_openset,
    view_agreement_psi,
)

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "recognition"
CLASSES = ("mug", "duck", "other")


def _cal(pooled: bool = True, threshold: float = 0.3) -> Calibration:
    # mug views lie 0.1..0.2 from their training views, duck views 0.3..0.4
    scores = {0: np.linspace(0.1, 0.2, 11), 1: np.linspace(0.3, 0.4, 11)}
    return Calibration(CLASSES, "other", scores, threshold, pooled)


def _view(label: str, novelty: float, view: int = 0, psi: float = 1.0) -> ViewAnswer:
    return ViewAnswer(label, psi, (), 2.0, 500, view, novelty=novelty)


def test_p_values_rank_the_novelty_among_calibration_views() -> None:
    per_class, pooled = _cal(pooled=False), _cal(pooled=True)
    assert per_class.p_value("mug", 0.0) == 1.0  # closer than every calibration view
    assert per_class.p_value("mug", 0.25) == pytest.approx(1 / 12)  # farther than all
    assert pooled.p_value("mug", 0.25) == pytest.approx(12 / 23)  # duck views are farther
    assert per_class.p_value("duck", 0.345) == pytest.approx(7 / 12)
    assert per_class.p_value("other", 5.0) == 0.5  # "other" views: neutral
    assert per_class.p_value("teddy", 0.0) == 0.0  # a label without calibration (learned)
    assert per_class.p_value("mug", math.nan) == 0.0  # no matcher: no evidence


def test_one_confident_wrong_view_cannot_outvote_three_doubtful_ones() -> None:
    cal = _cal(pooled=False)
    views = [ViewAnswer("duck", 1.0, (), 3.0, 500, 0, novelty=0.0), _view("mug", 0.185, 1),
             _view("mug", 0.185, 2), _view("mug", 0.185, 3)]  # fmt: skip
    paper = fuse(views)
    assert paper.label == "duck" and paper.psi == 1.0  # most confident view: all votes
    f = fuse_openset(views, cal, min_agreement=0.0)
    # the paper's label (the duck view has the largest vote margin), but that view speaks for
    # one view of four: at most 1/4, where the paper's fusion keeps Ψ = 1
    assert f.label == "duck" and f.psi == pytest.approx(0.25) and f.psi < cal.threshold
    # and with the view-agreement share (the daemon's 0.5) it is 0 at any threshold
    low = dataclasses.replace(cal, threshold=0.01)
    assert fuse_openset(views, low, 0.5).psi == 0.0
    assert Confidence("openset", low, 1.0, 0.5).fuse(views).psi == 0.0


def test_four_agreeing_views_far_from_everything_known_are_doubtful() -> None:
    cal = _cal(pooled=True)
    views = [_view("duck", 0.9, i) for i in range(4)]  # all "duck", all Ψ = 1
    assert fuse(views).psi == 1.0
    f = fuse_openset(views, cal)
    assert f.label == "duck" and f.psi == pytest.approx(1 / 23) and f.psi < cal.threshold


def test_four_typical_views_of_a_known_object_are_confident() -> None:
    cal = _cal(pooled=False)
    f = fuse_openset([_view("mug", 0.145, i) for i in range(4)], cal)
    assert f.label == "mug" and f.psi == pytest.approx(7 / 12) and f.psi >= cal.threshold


def test_votes_method_is_todays_fusion_with_the_agreement_rule() -> None:
    views = [_view("duck", 0.0, 0), _view("other", 0.0, 1), _view("other", 0.0, 2),
             _view("other", 0.0, 3)]  # fmt: skip
    c = Confidence("votes", None, 1.0, 0.5)
    f = c.fuse(views)
    assert f.label == fuse(views).label
    assert f.psi == view_agreement_psi(f.label, 1.0, [v.label for v in views], 0.5)
    assert c.threshold == 1.0
    with pytest.raises(ModelError):
        Confidence("openset", None, 1.0)
    with pytest.raises(ModelError):
        Confidence("softmax", None, 1.0)


def test_shipped_model_card_gives_the_gate_its_threshold() -> None:
    import json

    card = json.loads((MODEL / "model_card.json").read_text())
    conf = Confidence.from_model_dir(MODEL)
    assert conf.method == "openset" and conf.threshold == card["openset"]["threshold"]
    assert 0.0 < conf.threshold < 1.0
    # the gate reads it unless the config sets one (it used to fall back to 0.7)
    assert GateConfig().psi_thr is None
    assert gate_from_card(CloudConfig(), conf).gate.psi_thr == conf.threshold
    fixed = CloudConfig(gate=GateConfig(psi_thr=0.25))
    assert gate_from_card(fixed, conf).gate.psi_thr == 0.25
    votes = Confidence.from_model_dir(MODEL, "votes")
    assert gate_from_card(CloudConfig(), votes).gate.psi_thr == card["voter"]["psi_thr"]


def test_calibration_instances_are_disjoint_from_training_and_held_out() -> None:
    import json

    card = json.loads((MODEL / "model_card.json").read_text())
    split = card["data"]["split"]
    cal = card["openset"]["calibration"]["instances"]
    for cls, inst in cal.items():
        assert len(inst) >= 3
        assert not set(inst) & set(split["train"]["instances"][cls])
        assert not set(inst) & set(split["held_out"]["instances"][cls])


def test_recognizer_fills_novelty_from_the_same_esf_pass() -> None:
    from edge_server.recognition import Recognizer
    from edge_server.recognition.esf import esf
    from edge_server.recognition.onnx_voter import voter_features

    rec = Recognizer.from_model_dir(MODEL)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(800, 3)) * (0.1, 0.05, 0.02)
    a = rec.classify_view(pts)
    assert math.isfinite(a.novelty) and a.novelty > 0
    v = rec.voter.vote(voter_features(esf(pts)[None, :]))  # the voter's input is unchanged
    assert a.label == rec.classes[int(v.winner[0])]
    k = rec.classes.index(a.label)
    assert rec.matcher is not None
    from edge_server.recognition.esf import esf_set

    assert a.novelty == pytest.approx(
        float(rec.matcher.class_distances(esf_set(pts, seed=0, groups=4))[k]), rel=1e-5
    )


def test_aurc_counts_ties_in_expectation_and_threshold_rule() -> None:
    area, curve = aurc([1.0, 1.0, 1.0, 1.0], [True, False, False, False])
    assert area == pytest.approx(0.25)  # every prefix of a tie group has the group's risk
    area2, _ = aurc([4.0, 3.0, 2.0, 1.0], [False, False, False, True])
    assert area2 == pytest.approx((0 + 0 + 0 + 0.25) / 4)
    assert curve[-1] == (1.0, 0.25)
    assert _threshold([float(x) for x in range(100)], 0.05) == 5.0  # 5 of 100 below
    assert _threshold([-math.inf] * 10 + [1.0] * 90, 0.05) == -math.inf


def test_universe_rule_holds() -> None:
    fams = families()
    assert len(fams) >= 40
    assert len({f.source for f in fams}) >= 2 and {f.source for f in fams} <= set(SOURCES)
    assert len({f.name for f in fams}) == len(fams)  # one family per name
    known = {"mug", "bottle", "bowl", "can", "box", "book", "jenga", "duck", "ball",
             "toy_brick", "tray"}  # fmt: skip
    table = SynonymTable()
    assert not [f.name for f in fams if table.lookup(f.name) in known]
    assert any("synonym" in why for why in EXCLUDED.values())


def test_p_values_equal_crepes_unsmoothed_p() -> None:
    from crepes import ConformalClassifier

    from edge_server.recognition.openset import _p

    rng = np.random.default_rng(5)
    cal = np.round(rng.gamma(2.0, 0.1, 300), 2)  # ties on purpose
    test = np.concatenate([np.round(rng.gamma(2.0, 0.1, 200), 2), cal[:20], [0.0, 9.0]])
    ref = ConformalClassifier().fit(cal).predict_p(test[:, None], smoothing=False)[:, 0]
    ours = np.array([_p(np.sort(cal), float(x)) for x in test])
    assert np.allclose(ours, ref)


def test_ratio_score_and_voter_p_make_a_view_doubtful() -> None:
    from edge_server.recognition.openset import shape_score

    # ratio calibration: known views are 0.2..0.5 as far from their class as from any negative
    cal = Calibration(CLASSES, "other", {0: np.linspace(0.2, 0.5, 11)}, 0.1, True, "ratio",
                      np.linspace(-2.0, -1.0, 11))  # fmt: skip
    near_neg = ViewAnswer("mug", 1.0, (), 2.0, 500, 0, decision_margin=1.5,
                          novelty=0.2, ref_distance=0.1)  # fmt: skip
    assert shape_score(near_neg, "ratio") == pytest.approx(2.0)
    assert shape_score(near_neg, "novelty") == pytest.approx(0.2)
    assert cal.p_view(near_neg) == pytest.approx(1 / 12)  # nearer a negative than its class
    typical = dataclasses.replace(near_neg, ref_distance=0.6)  # ratio 1/3
    assert cal.p_view(typical) == pytest.approx(7 / 12)  # shape and voter p both 7/12
    # the voter's p: a weak winning decision (nonconformity 0.1 above every calibration one)
    weak = dataclasses.replace(typical, decision_margin=-0.1)
    assert cal.p_view(weak) == pytest.approx(1 / 12)  # min(shape p, voter p)
    assert cal.p_view(dataclasses.replace(typical, ref_distance=math.nan)) == 0.0
    assert cal.p_view(dataclasses.replace(typical, label="other")) == 0.5
    with pytest.raises(ModelError):
        Calibration(CLASSES, "other", {}, 0.1, True, "softmax")


def test_reference_views_round_trip_and_nearest_distance(tmp_path: Path) -> None:
    from edge_server.recognition.matcher import ReferenceViews, set_stats

    rng = np.random.default_rng(1)
    sets = rng.dirichlet(np.ones(640), size=(6, 4)).astype(np.float32)
    stats = [set_stats(s) for s in sets]
    refs = ReferenceViews(np.stack([c for c, _ in stats]), np.stack([s for _, s in stats]))
    refs.save(tmp_path / "neg.npz")
    back = ReferenceViews.load(tmp_path / "neg.npz")
    assert len(back) == 6
    assert back.min_distance(sets[2]) == pytest.approx(0.0, abs=0.02)  # uint8 sqrt scale
    far = rng.dirichlet(np.ones(640) * 0.05, size=4).astype(np.float32)
    assert back.min_distance(far) > 0.5
    with pytest.raises(ModelError):
        ReferenceViews.load(tmp_path / "missing.npz")


def test_shipped_model_computes_the_reference_distance() -> None:
    from edge_server.recognition import Recognizer
    from edge_server.recognition.esf import esf_set

    rec = Recognizer.from_model_dir(MODEL)
    assert rec.negatives is not None and rec.matcher is not None and len(rec.negatives) > 1000
    conf = Confidence.from_model_dir(MODEL)
    assert conf.calibration is not None and conf.calibration.score == "ratio"
    assert conf.calibration.voter_scores is not None
    pts = np.random.default_rng(3).normal(size=(800, 3)) * (0.1, 0.05, 0.02)
    a = rec.classify_view(pts)
    s = esf_set(pts, seed=0, groups=4)
    other = float(rec.matcher.class_distances(s)[rec.classes.index("other")])
    assert a.ref_distance == pytest.approx(min(other, rec.negatives.min_distance(s)), rel=1e-5)
    assert 0.0 <= conf.calibration.p_view(a) <= 1.0


def test_negative_universe_is_outside_training_dev_and_evaluation() -> None:
    from edge_server.training.dataset import plan
    from edge_server.training.negatives import RANDOM_URDFS, plan_negatives

    jobs = plan_negatives()
    urdfs = {j.instance for j in jobs if j.cls == "other"}
    assert urdfs == set(RANDOM_URDFS)
    # the training and held-out random_urdfs and the development set (300-339) are not among
    # them; the evaluation universe has no random_urdf at all
    used = {j.instance % 1000 for j in plan() if j.source == "random_urdfs"}
    assert used and not urdfs & (used | set(range(300, 340)))
    assert not any("random_urdfs" in f.path for f in families())
    assert {j.path for j in jobs if j.source == "S"} == {"hull", "superellipsoid", "prism",
                                                         "compound", "tube"}  # fmt: skip
