"""The view matcher of the view-planning paper (Eq. 1–2): nearest training view per class.

Descriptor set of a view (DESIGN.md §5 leaves it to us): the view's 20 000 ESF triples split into
`GROUPS` = 4 disjoint groups of 5 000, one L1-normalised 640-bin histogram per group, all sharing
the view's scaling, grid and D2/D3 maxima (`esf.esf_set`). It costs one ESF. Its centroid is the
view's ESF; its standard deviation (population, 1/|q| as in the paper) measures how stable each
bin is under the triple sampling, which is larger for thin, sparse or cluttered views.

d(q, V) = L1(C_q, C_V) + L1(Std_q, Std_V)  (Eq. 1); per class m_p = min over its views (Eq. 2).
Confidence S = 1 - d1/d2 ∈ [0, 1] from the best (d1) and second-best (d2) class distances: how
clearly the winning class stands out. A recognition counts only if S > R (the paper's rejection
threshold); otherwise it is doubtful.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import ModelError, RecognitionError
from edge_server.recognition._esf_kernel import l1_rows

GROUPS = 4
"""Histograms in a view's descriptor set."""


def set_stats(desc_set: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G, 640) descriptor set → (centroid, population standard deviation), each (640,) float32."""
    s = np.asarray(desc_set, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] < 1:
        raise RecognitionError(f"a descriptor set must be (G, F) with G ≥ 1, got {s.shape}")
    return s.mean(axis=0).astype(np.float32), s.std(axis=0).astype(np.float32)


@dataclass(frozen=True)
class Match:
    """Matcher answer: winning class index, S = 1 - d1/d2, margin d2 - d1, per-class distances."""

    winner: int
    psi: float
    margin: float
    class_distances: np.ndarray


class ViewMatcher:
    """Training views' set statistics and the L1 matching of Eq. 1–2."""

    def __init__(
        self,
        centroids: np.ndarray,
        stds: np.ndarray,
        labels: np.ndarray,
        classes: tuple[str, ...],
        r: float = 0.0,
    ) -> None:
        lab = np.asarray(labels, dtype=np.int64)
        if centroids.shape != stds.shape or centroids.shape[0] != lab.shape[0]:
            raise ModelError("matcher centroids, stds and labels disagree in shape")
        if set(np.unique(lab).tolist()) != set(range(len(classes))):
            raise ModelError("every class must have at least one training view in the matcher")
        order = np.argsort(lab, kind="stable")
        self.labels = lab[order]
        # one (V, 2F) table: the L1 of the concatenation is the sum of both L1 terms of Eq. 1
        self._table = np.ascontiguousarray(
            np.hstack([centroids[order], stds[order]]), dtype=np.float32
        )
        self._starts = np.searchsorted(self.labels, np.arange(len(classes)))
        self.classes = classes
        self.r = float(r)

    def class_distances(self, desc_set: np.ndarray) -> np.ndarray:
        """Per-class distance m_p = min over the class's training views of Eq. 1, shape (K,)."""
        c, s = set_stats(desc_set)
        q = np.concatenate([c, s])
        if q.shape[0] != self._table.shape[1]:
            raise RecognitionError(f"descriptor length {c.shape[0]} does not match the matcher")
        d = l1_rows(self._table, q.astype(np.float32))
        out: np.ndarray = np.minimum.reduceat(d, self._starts)
        return out

    def class_distance(self, desc_set: np.ndarray, k: int) -> float:
        """m_k of Eq. 2 for one class k: the distance to that class's nearest training view."""
        c, s = set_stats(desc_set)
        q = np.concatenate([c, s])
        if q.shape[0] != self._table.shape[1]:
            raise RecognitionError(f"descriptor length {c.shape[0]} does not match the matcher")
        end = self._starts[k + 1] if k + 1 < len(self._starts) else self._table.shape[0]
        rows = self._table[self._starts[k] : end]
        return float(l1_rows(rows, q.astype(np.float32)).min())

    def match(self, desc_set: np.ndarray) -> Match:
        """Best class, its confidence S = 1 - d1/d2 and the margin d2 - d1."""
        m = self.class_distances(desc_set)
        order = np.argsort(m, kind="stable")
        d1, d2 = float(m[order[0]]), float(m[order[1]]) if m.shape[0] > 1 else float("inf")
        psi = 1.0 - d1 / d2 if d2 > 0 else 0.0
        return Match(winner=int(order[0]), psi=psi, margin=d2 - d1, class_distances=m)

    def save(self, path: Path) -> None:
        """Write the matcher as a compressed .npz, tables quantised to uint8 on a square-root
        scale (q = round(255·sqrt(x / max)); bins near zero keep their resolution)."""
        tables = quantise_tables(self._table)
        tables["labels"] = self.labels.astype(np.int16)
        tables["classes"] = np.array(self.classes)
        tables["r"] = np.asarray(self.r, dtype=np.float64)
        np.savez_compressed(path, allow_pickle=False, **tables)

    @classmethod
    def load(cls, path: Path) -> ViewMatcher:
        """Read a matcher written by `save`; raises `ModelError` if it is missing or malformed."""
        try:
            with np.load(path, allow_pickle=False) as z:
                c, s = dequantise_tables(z)
                return cls(c, s, z["labels"], tuple(str(c) for c in z["classes"]), float(z["r"]))
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"cannot load the view matcher from {path}: {exc}") from exc


def quantise_tables(table: np.ndarray) -> dict[str, np.ndarray]:
    """(V, 2F) centroid ‖ std table → uint8 square-root-scale arrays + their maxima (for .npz)."""
    f = table.shape[1] // 2
    out: dict[str, np.ndarray] = {}
    for name, a in (("centroids", table[:, :f]), ("stds", table[:, f:])):
        top = float(a.max()) if a.size else 0.0
        q = np.round(255.0 * np.sqrt(a / top)) if top > 0 else np.zeros_like(a)
        out[name] = q.astype(np.uint8)
        out[f"{name}_max"] = np.asarray(top, dtype=np.float64)
    return out


def dequantise_tables(z: Any) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `quantise_tables` (centroids, stds as float32)."""
    c = (z["centroids"].astype(np.float32) / 255.0) ** 2 * float(z["centroids_max"])
    s = (z["stds"].astype(np.float32) / 255.0) ** 2 * float(z["stds_max"])
    return c, s


class ReferenceViews:
    """Descriptor-set statistics of reference views without classes — the open-set negatives
    (`edge_server.training.negatives`): how close is a view to anything that is not a known
    class? Same Eq. 1 distance and the same uint8 file format as the matcher's tables."""

    def __init__(self, centroids: np.ndarray, stds: np.ndarray) -> None:
        if centroids.shape != stds.shape or centroids.ndim != 2 or centroids.shape[0] < 1:
            raise ModelError(f"reference views need (V, F) tables, got {centroids.shape}")
        self._table = np.ascontiguousarray(np.hstack([centroids, stds]), dtype=np.float32)

    def __len__(self) -> int:
        return int(self._table.shape[0])

    def min_distance(self, desc_set: np.ndarray) -> float:
        """Eq. 1 distance from a view's descriptor set to the nearest reference view."""
        c, s = set_stats(desc_set)
        q = np.concatenate([c, s])
        if q.shape[0] != self._table.shape[1]:
            raise RecognitionError(f"descriptor length {c.shape[0]} does not match the references")
        return float(l1_rows(self._table, q.astype(np.float32)).min())

    def save(self, path: Path) -> None:
        np.savez_compressed(path, allow_pickle=False, **quantise_tables(self._table))

    @classmethod
    def load(cls, path: Path) -> ReferenceViews:
        """Read a file written by `save` (`ModelError` if it is missing or malformed)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(*dequantise_tables(z))
        except (OSError, KeyError, ValueError) as exc:
            raise ModelError(f"cannot load reference views from {path}: {exc}") from exc
