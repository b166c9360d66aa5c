"""What an incremental training starts from: a model directory's descriptor cache.

`descriptors.npz` (written into every model `robocloud train --meshes` / `robocloud label`
makes, and shipped with `models/recognition`) holds, with a provenance index per row:

- `sv_*`: the voter's **support vectors** (√ESF, float16) and their classes. An RBF SVC refit
  on its own support vectors finds the same decision function (the dropped views have zero dual
  weight and satisfy the margin): measured on the shipped model, the refit's pairwise decisions
  on the 240 held-out check views differ by at most 0.004 from the shipped ones (float16
  storage included) and every label is the same. So the 9 104 shipped training views need not
  be shipped or re-rendered: 1 584 rows do. What this loses: a shipped view that was not a
  support vector stays out when a *new* class's boundary is fitted against that class;
- `ho_*`: held-out views (√ESF) — the shipped model's 240 held-out-instance check views, and
  the planar views of every mesh added later — for the before/after check;
- `m_source`, `cal_source`: provenance of the matcher's rows (matcher.npz) and of the open-set
  calibration views (openset.npz), so a class can be re-trained or replaced source by source;
- `sources`: JSON list of {label, kind (shipped | meshes | log | knowledge), key, detail}.

Without the file (a model trained by the full `robocloud train`) it is derived: the support
vectors from the ONNX graph (exact float32), held-out views from voter_check.npz.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import ModelError

FILE = "descriptors.npz"


@dataclass(eq=False)
class Base:
    """A model's trainable state (arrays by row; `sources` indexed by the *_source arrays)."""

    classes: list[str]
    other: str
    card: dict[str, Any]
    sv_feat: np.ndarray
    sv_label: np.ndarray
    sv_source: np.ndarray
    ho_feat: np.ndarray
    ho_label: np.ndarray
    ho_source: np.ndarray
    m_cent: np.ndarray
    m_std: np.ndarray
    m_label: np.ndarray
    m_source: np.ndarray
    cal_score: np.ndarray
    cal_label: np.ndarray
    cal_source: np.ndarray
    sources: list[dict[str, Any]] = field(default_factory=list)
    cal_novelty: np.ndarray | None = None  # openset.npz `novelty` (None: same as cal_score)
    cal_voter: np.ndarray | None = None  # openset.npz `voter_score` (None: not calibrated)

    def __post_init__(self) -> None:
        if self.cal_novelty is None:
            self.cal_novelty = self.cal_score.copy()
        if self.cal_voter is None:
            self.cal_voter = np.full(self.cal_score.shape, np.nan)


def _onnx_support_vectors(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import onnx

    model = onnx.load(str(path))
    node = next((n for n in model.graph.node if n.op_type == "SVMClassifier"), None)
    if node is None:
        raise ModelError(f"{path}: no SVMClassifier node")
    a = {x.name: onnx.helper.get_attribute_value(x) for x in node.attribute}
    per = np.asarray(a["vectors_per_class"], dtype=np.int64)
    sv = np.asarray(a["support_vectors"], dtype=np.float32).reshape(int(per.sum()), -1)
    return sv, np.repeat(np.arange(per.size), per).astype(np.int64)


def load_base(model_dir: Path) -> Base:
    """The descriptor cache of `model_dir` (derived when it has no descriptors.npz)."""
    from edge_server.recognition.matcher import ViewMatcher

    try:
        card = json.loads((model_dir / "model_card.json").read_text())
        classes = [str(c) for c in card["classes"]]
        matcher = ViewMatcher.load(model_dir / "matcher.npz")
        with np.load(model_dir / "openset.npz", allow_pickle=False) as z:
            cal_score, cal_label = z["score"].astype(np.float64), z["label"].astype(np.int64)
            cal_nov = z["novelty"].astype(np.float64) if "novelty" in z.files else None
            cal_vot = z["voter_score"].astype(np.float64) if "voter_score" in z.files else None
    except (OSError, KeyError, ValueError) as exc:
        raise ModelError(f"{model_dir}: not a complete model directory: {exc}") from exc
    f = matcher._table.shape[1] // 2
    m_cent, m_std = matcher._table[:, :f].copy(), matcher._table[:, f:].copy()
    path = model_dir / FILE
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        return Base(
            classes, str(card["other_class"]), card,
            d["sv_feat"].astype(np.float32), d["sv_label"].astype(np.int64),
            d["sv_source"].astype(np.int64), d["ho_feat"].astype(np.float32),
            d["ho_label"].astype(np.int64), d["ho_source"].astype(np.int64),
            m_cent, m_std, matcher.labels.astype(np.int64), d["m_source"].astype(np.int64),
            cal_score, cal_label, d["cal_source"].astype(np.int64),
            json.loads(str(d["sources"])), cal_nov, cal_vot,
        )  # fmt: skip
    sv, sv_label = _onnx_support_vectors(model_dir / card["voter"]["file"])
    with np.load(model_dir / "voter_check.npz", allow_pickle=False) as z:
        ho_feat, ho_label = z["features"].astype(np.float32), z["labels"].astype(np.int64)
    sources = [
        {"label": c, "kind": "shipped", "key": f"shipped:{c}",
         "detail": card.get("command", "robocloud train")}
        for c in classes
    ]  # fmt: skip
    return Base(
        classes, str(card["other_class"]), card, sv, sv_label, sv_label.copy(), ho_feat,
        ho_label, ho_label.copy(), m_cent, m_std, matcher.labels.astype(np.int64),
        matcher.labels.astype(np.int64), cal_score, cal_label, cal_label.copy(), sources,
        cal_nov, cal_vot,
    )  # fmt: skip


def save_descriptors(path: Path, b: Base) -> None:
    """Write the descriptor cache (float16 features, int16 indices, compressed)."""
    np.savez_compressed(
        path,
        sv_feat=b.sv_feat.astype(np.float16),
        sv_label=b.sv_label.astype(np.int16),
        sv_source=b.sv_source.astype(np.int16),
        ho_feat=b.ho_feat.astype(np.float16),
        ho_label=b.ho_label.astype(np.int16),
        ho_source=b.ho_source.astype(np.int16),
        m_source=b.m_source.astype(np.int16),
        cal_source=b.cal_source.astype(np.int16),
        sources=np.array(json.dumps(b.sources)),
    )
