"""One view's answer and the fusion of a viewpoint set (the paper's aggregative method).

The most confident view wins; ties go to the larger vote margin, then to the view with more points,
then to the earlier view. The fused answer names the winning view.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from edge_server.errors import RecognitionError


@dataclass(frozen=True)
class ViewAnswer:
    """One recogniser's answer for one view of an object.

    label: class name.
    psi: confidence in [0, 1] — voter: votes(winner)/(K-1); matcher: 1 - d1/d2.
    votes: per-class votes in class order (empty for the matcher).
    margin: voter: votes(winner) minus the runner-up's; matcher: d2 - d1 (class distances).
    n_points: points in the view; view: its index in the viewpoint set.
    ms: per-stage latency in milliseconds, by stage name.
    decision_margin: voter: the smallest of the winner's pairwise SVM decisions (continuous;
        on the validation split it ranks right above wrong answers with AUC 0.79, where Ψ is
        1 for 99.7 % of views); matcher: d2 - d1. Informational: fusion does not use it.
    novelty: voter: the view matcher's Eq. 1 distance to the nearest training view of the
        chosen class (NaN without a matcher); matcher: d1. The open-set confidence
        (`openset.py`) turns it into a p-value.
    ref_distance: voter: the Eq. 1 distance to the nearest view of anything that is not a
        known class — the matcher's `other` views and the model's open-set negatives
        (`edge_server.training.negatives`); NaN when the model has none.
    """

    label: str
    psi: float
    votes: tuple[int, ...]
    margin: float
    n_points: int
    view: int = 0
    ms: Mapping[str, float] = field(default_factory=dict)
    decision_margin: float = 0.0
    novelty: float = math.nan
    ref_distance: float = math.nan


@dataclass(frozen=True)
class FusedAnswer:
    """The fused answer for an object: the winning view's label and confidence."""

    label: str
    psi: float
    winning_view: int
    margin: float
    n_views: int
    views: tuple[ViewAnswer, ...]


def _key(a: ViewAnswer) -> tuple[float, float, int]:
    return (a.psi, a.margin, a.n_points)


def fuse(answers: Sequence[ViewAnswer]) -> FusedAnswer:
    """Fuse the answers of a viewpoint set: highest Ψ, then vote margin, then points, then order."""
    if not answers:
        raise RecognitionError("cannot fuse an empty set of views")
    best = answers[0]
    for a in answers[1:]:
        if _key(a) > _key(best):  # strict: an exact tie keeps the earlier view
            best = a
    return FusedAnswer(
        label=best.label,
        psi=best.psi,
        winning_view=best.view,
        margin=best.margin,
        n_views=len(answers),
        views=tuple(answers),
    )
