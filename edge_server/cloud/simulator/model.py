"""The simulator's latency model and failure injection (pure, seeded).

Latency (s) = scale · m(h) · X · T, with
  X ~ LogNormal(−σ²/2, σ)                  the body, E[X] = 1;
  T = 1, or with probability `tail_prob` a Pareto(xm=`tail_xm`, α=`tail_alpha`) factor:
                                           the heavy tail (CloudSight queued behind people);
  m(h) = mean_s · (1 + a·cos(2π(h − peak)/24)) / E[T]   hour-of-day drift.
The 24 hourly means average exactly to `mean_s`: by default the paper's CloudSight figure,
12.26 s "unstable" under 4G (Figure 1), and its t_est of 12.81 s sits inside the drift band.
`scale` shrinks everything for tests and the demo (0.01 → a 123 ms mean). `fixed_s` pins
every latency (deadline tests).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from edge_server.errors import CloudConfigError


@dataclass(frozen=True)
class LatencyModel:
    """Parameters above; all times in seconds, before `scale`."""

    mean_s: float = 12.26
    sigma: float = 0.35
    drift_amplitude: float = 0.25
    peak_hour: float = 20.0
    tail_prob: float = 0.08
    tail_xm: float = 1.5
    tail_alpha: float = 2.2
    scale: float = 1.0
    fixed_s: float | None = None

    def __post_init__(self) -> None:
        if not (self.mean_s > 0 and self.sigma >= 0 and 0 <= self.drift_amplitude < 1):
            raise CloudConfigError("sim.latency: need mean_s > 0, sigma >= 0, 0 <= drift < 1")
        if not (0 <= self.tail_prob <= 1 and self.tail_xm >= 1 and self.tail_alpha > 1):
            raise CloudConfigError("sim.latency: need tail_prob in [0,1], xm >= 1, alpha > 1")
        if not self.scale > 0 or (self.fixed_s is not None and self.fixed_s < 0):
            raise CloudConfigError("sim.latency: need scale > 0 and fixed_s >= 0")

    @property
    def tail_mean(self) -> float:
        """E[T]."""
        pareto_mean = self.tail_xm * self.tail_alpha / (self.tail_alpha - 1)
        return 1 - self.tail_prob + self.tail_prob * pareto_mean

    def mean_at(self, hour: float) -> float:
        """Expected latency (s, scaled) at hour-of-day `hour` in [0, 24)."""
        if self.fixed_s is not None:
            return self.fixed_s
        drift = 1 + self.drift_amplitude * math.cos(2 * math.pi * (hour - self.peak_hour) / 24)
        return self.scale * self.mean_s * drift

    def sample(self, rng: np.random.Generator, hour: float, n: int = 1) -> np.ndarray:
        """`n` latencies (s, scaled) at hour-of-day `hour`."""
        if self.fixed_s is not None:
            return np.full(n, self.fixed_s)
        body = rng.lognormal(-0.5 * self.sigma**2, self.sigma, n)
        tail = np.where(
            rng.random(n) < self.tail_prob,
            self.tail_xm * (1.0 - rng.random(n)) ** (-1.0 / self.tail_alpha),
            1.0,
        )
        return self.mean_at(hour) / self.tail_mean * body * tail


class Fault(enum.Enum):
    """What the simulator does to one request instead of (or on top of) answering it."""

    NONE = "none"
    HANG = "hang"  # never answers (Google: holds the reply; CloudSight: stays not completed)
    HTTP_500 = "http_500"
    HTTP_503 = "http_503"
    HTTP_429 = "http_429"  # with Retry-After
    SKIPPED = "skipped"  # CloudSight status skipped; Google: an empty annotation
    TIMEOUT = "timeout"  # CloudSight status timeout
    MALFORMED = "malformed"  # 200 with a body that is not JSON
    SLOW_BODY = "slow_body"  # headers at once, then the body a byte at a time


@dataclass(frozen=True)
class FaultModel:
    """Probability of each fault per request (the rest answer normally); sum <= 1.

    wrong_label is drawn independently, on top: with that probability an answered request names
    a wrong object (`wrong_label()`: its top name swapped for another of the recogniser's
    public names, the score kept) — the poisoning the knowledge loop's guards must resist."""

    hang: float = 0.0
    http_500: float = 0.0
    http_503: float = 0.0
    http_429: float = 0.0
    skipped: float = 0.0
    timeout: float = 0.0
    malformed: float = 0.0
    slow_body: float = 0.0
    wrong_label: float = 0.0
    retry_after_s: float = 1.0

    def __post_init__(self) -> None:
        probs = self._probs()
        if any(p < 0 for p in probs) or sum(probs) > 1 + 1e-9:
            raise CloudConfigError("sim.faults: probabilities must be >= 0 and sum to <= 1")
        if not 0.0 <= self.wrong_label <= 1.0:
            raise CloudConfigError("sim.faults: wrong_label must be in [0, 1]")

    def _probs(self) -> list[float]:
        return [
            self.hang, self.http_500, self.http_503, self.http_429,
            self.skipped, self.timeout, self.malformed, self.slow_body,
        ]  # fmt: skip

    def draw(self, rng: np.random.Generator) -> Fault:
        """One fault for one request."""
        u = float(rng.random())
        faults = [
            Fault.HANG, Fault.HTTP_500, Fault.HTTP_503, Fault.HTTP_429,
            Fault.SKIPPED, Fault.TIMEOUT, Fault.MALFORMED, Fault.SLOW_BODY,
        ]  # fmt: skip
        for fault, p in zip(faults, self._probs(), strict=True):
            if u < p:
                return fault
            u -= p
        return Fault.NONE


def wrong_label(
    ranked: tuple[tuple[str, float], ...],
    rng: np.random.Generator,
    pool: Sequence[str] | None = None,
) -> tuple[tuple[str, float], ...]:
    """`ranked` ((name, score), best first) with the top name replaced by a wrong one, drawn
    uniformly from `pool` (default: every other name in `ranked`); the top score is kept, so a
    score threshold alone cannot tell. The replaced name leaves the ranking."""
    top, score = ranked[0]
    names = [n for n in (pool if pool is not None else [n for n, _ in ranked]) if n != top]
    if not names:
        return ranked
    wrong = names[int(rng.integers(len(names)))]
    rest = tuple((n, s) for n, s in ranked[1:] if n != wrong)
    return ((wrong, score), *rest)
