"""The knowledge loop's run-time API: teach after a public answer, look up before asking.

    kb = KnowledgeBase.open("var/map.sqlite", KnowledgeConfig(), recognizer=rec)
    hit = await kb.alookup(view_points, mission_doubtful=True)   # LearnedAnswer | None
    if hit: label, source = hit.label, "learned"                  # no cloud call
    else:   resolved = await phase.resolve(...)
            if resolved.source == "public":
                await kb.ateach(resolved.label, service, resolved.confidence, view_points,
                                robot_id, request_id, stamp)

Views are (N, 3) clouds (metres; their ESF descriptor sets are computed here, seeded as the
mission model's) or (G, 640) descriptor sets. Matching is the view matcher's Eq. 1 (L1 of set
centroids + L1 of set standard deviations) against the *accepted* exemplars (guards.py), so a
label is usable the moment it is accepted. A view votes for learned label L only when its
nearest accepted L view is closer than the nearest view of every known class of the mission
matcher and of every other stored label, accepted or not (pending evidence of another label is
a rival: a new kind of object must not be swallowed by the first label learned):
S = 1 - d_L / d_rival > `min_psi`; the object is answered L when
at least `min_view_share` of its views vote L. The lookup is only consulted for doubtful mission
answers: a learned match never replaces a confident mission answer.

Threading: state changes serialise on one lock; `a*` wrappers run on two single-thread pools
(writes: one SQLite writer with its fsyncs; lookups: ESF + matching) so the event loop never
blocks.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import math
import threading
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from edge_server.errors import EdgeError, KnowledgeError
from edge_server.knowledge import guards
from edge_server.knowledge.guards import GuardConfig, Status
from edge_server.knowledge.shapes import descriptor_set, l1, set_vector, view_score
from edge_server.knowledge.store import KnowledgeStore, StoredExemplar, StoredView
from edge_server.recognition.esf import N_BINS
from edge_server.recognition.matcher import ViewMatcher

log = logging.getLogger(__name__)
T = TypeVar("T")
Listener = Callable[[str, str], None]


@dataclass(frozen=True)
class KnowledgeConfig:
    """guards: acceptance rules. min_view_share: share of an object's views (0, 1] that must vote
    for the learned label. min_psi: a view votes only with S above this, in [0, 1).
    synchronous: SQLite sync mode. esf_seed: seed of the descriptors computed here.
    audit_every: every n-th learned answer of a label is flagged `audit` (0: never): the
    caller answers locally and asks the public cloud in the background, teaching its answer,
    so that a label learned from wrong answers meets contradicting evidence."""

    guards: GuardConfig = field(default_factory=GuardConfig)
    min_view_share: float = 0.75
    min_psi: float = 0.0
    synchronous: str = "FULL"
    esf_seed: int = 0
    audit_every: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.min_view_share <= 1.0 or not 0.0 <= self.min_psi < 1.0:
            raise KnowledgeError("knowledge: min_view_share in (0, 1], min_psi in [0, 1)")
        if self.audit_every < 0:
            raise KnowledgeError("knowledge: audit_every must be >= 0 (0: never)")


@dataclass(frozen=True)
class LearnedAnswer:
    """A local answer from learned knowledge: label, Ψ = best voting view's S in (0, 1],
    votes / n_views, and the evidence behind the label (accepted exemplars, services)."""

    label: str
    psi: float
    votes: int
    n_views: int
    evidence: dict[str, Any]
    audit: bool = False


@dataclass(frozen=True)
class TeachOutcome:
    """What happened to a public answer: status is "learned" (the label is accepted now),
    "pending" (stored, waiting for agreeing evidence), "conflicting" (stored, contradicted),
    "rejected" (nothing stored; reason: no_label / known_class / low_score / no_views) or
    "duplicate" (this request was taught already)."""

    status: str
    label: str
    reason: str
    version: int
    exemplar_id: int | None = None


@dataclass
class _Ex:
    row: StoredExemplar
    vecs: np.ndarray  # (V, 1280): set centroid ‖ set std per view
    known_ref: float  # distance to the nearest known-class training view


class KnowledgeBase:
    """Learned labels over a `KnowledgeStore`; see the module doc."""

    def __init__(
        self,
        store: KnowledgeStore,
        cfg: KnowledgeConfig,
        known: Sequence[str],
        matcher: ViewMatcher | None = None,
        other_class: str = "other",
        maps_to: Callable[[str], str | None] = lambda _t: None,
    ) -> None:
        self.store, self.cfg, self.known = store, cfg, tuple(known)
        self.maps_to = maps_to
        self._matcher = matcher
        self._known_idx = np.array(
            [i for i, c in enumerate(matcher.classes) if c != other_class] if matcher else [],
            dtype=np.int64,
        )
        self._lock = threading.RLock()
        self.counters: Counter[str] = Counter()
        self._hits: Counter[str] = Counter()
        self._listeners: list[Listener] = []
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kb-writer")
        self._reader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kb-lookup")
        self._ex: list[_Ex] = []
        self._pair = np.zeros((0, 0), dtype=np.float32)
        self._status: list[Status] = []
        self._table = np.zeros((0, 2 * N_BINS), dtype=np.float32)
        self._table_labels: list[tuple[str, bool]] = []
        for row in store.exemplars():
            self._append(row)
        self._reassess(log_changes=False)

    @classmethod
    def open(
        cls, db_path: str | Path, config: KnowledgeConfig | None = None, recognizer: Any = None,
        maps_to: Callable[[str], str | None] | None = None,
    ) -> KnowledgeBase:  # fmt: skip
        """Open (or create) the store. recognizer: the mission `Recognizer` — its classes are the
        known ones and its view matcher the known reference (without one nothing is known)."""
        cfg = config or KnowledgeConfig()
        store = KnowledgeStore(db_path, cfg.synchronous)
        known: tuple[str, ...] = tuple(recognizer.classes) if recognizer is not None else ()
        matcher = getattr(recognizer, "matcher", None)
        other = recognizer.other_class if recognizer is not None else "other"
        if maps_to is None:
            from edge_server.cloud.synonyms import SynonymTable

            maps_to = SynonymTable().lookup
        return cls(store, cfg, known, matcher, other, maps_to)

    # ---- cache --------------------------------------------------------------------------------
    def _known_ref(self, sets: Sequence[np.ndarray]) -> float:
        if self._matcher is None or self._known_idx.size == 0:
            return math.inf
        return float(min(self._matcher.class_distances(s)[self._known_idx].min() for s in sets))

    def _append(self, row: StoredExemplar) -> None:
        sets = [v.descriptors for v in row.views]
        vecs = np.stack([set_vector(s) for s in sets])
        ex = _Ex(row, vecs, self._known_ref(sets))
        d_new = np.array([l1(vecs, e.vecs).min() for e in self._ex], dtype=np.float32)
        n = len(self._ex)
        pair = np.zeros((n + 1, n + 1), dtype=np.float32)
        pair[:n, :n] = self._pair
        pair[n, :n] = pair[:n, n] = d_new
        self._pair = pair
        self._ex.append(ex)
        self._status.append(Status.PENDING)

    def _reassess(self, log_changes: bool = True) -> None:
        """Recompute statuses and the lookup table (under the lock, after every change)."""
        before = self.label_status()
        exs = [guards.Exemplar(e.row.label, e.row.service, e.row.score) for e in self._ex]
        ref = np.array([e.known_ref for e in self._ex]) if self._matcher is not None else None
        agree = guards.support(self._pair, ref, self.cfg.guards)
        self._status = guards.statuses(exs, self._pair, agree, self.cfg.guards)
        # every live exemplar's views; only accepted ones answer, the others are rivals
        self._table = (
            np.concatenate([e.vecs for e in self._ex])
            if self._ex
            else np.zeros((0, 2 * N_BINS), np.float32)
        )
        self._table_labels = [
            (e.row.label, s is Status.ACCEPTED)
            for e, s in zip(self._ex, self._status, strict=True)
            for _ in range(e.vecs.shape[0])
        ]
        after = self.label_status()
        for label in sorted(set(before) | set(after)):
            if before.get(label) != after.get(label) and log_changes:
                self.store.log("status", label, {"from": before.get(label), "to": after.get(label)})
                log.info("knowledge: %s %s -> %s", label, before.get(label), after.get(label))
                for fn in self._listeners:
                    fn(label, after.get(label, "deleted"))

    def subscribe(self, fn: Listener) -> None:
        """fn(label, new status) after a label's status changes (on the writer's thread)."""
        self._listeners.append(fn)

    # ---- reads --------------------------------------------------------------------------------
    def label_status(self) -> dict[str, str]:
        """label → "learned" | "conflicting" | "pending"."""
        with self._lock:
            out: dict[str, str] = {}
            rank = {"learned": 2, "conflicting": 1, "pending": 0}
            for e, s in zip(self._ex, self._status, strict=True):
                name = "learned" if s is Status.ACCEPTED else s.value
                cur = out.get(e.row.label)
                if cur is None or rank[name] > rank[cur]:
                    out[e.row.label] = name
            return out

    def is_learned(self, label: str) -> bool:
        """True for an accepted learned label (e.g. a retrained voter's winner: report it with
        source "learned", not "mission")."""
        return self.label_status().get(guards.canonical(label)) == "learned"

    def accepted(self) -> list[StoredExemplar]:
        """The accepted exemplars (what lookup and the retrainer use), oldest first."""
        with self._lock:
            return [
                e.row for e, s in zip(self._ex, self._status, strict=True) if s is Status.ACCEPTED
            ]

    def listing(self) -> dict[str, Any]:
        """GET /knowledge: version, every label with its status and evidence (provenance)."""
        with self._lock:
            st = self.label_status()
            labels: dict[str, dict[str, Any]] = {}
            for e, s in zip(self._ex, self._status, strict=True):
                r = e.row
                item = labels.setdefault(
                    r.label, {"label": r.label, "status": st[r.label], "exemplars": 0,
                              "accepted": 0, "views": 0, "evidence": []},
                )  # fmt: skip
                item["exemplars"] += 1
                item["accepted"] += int(s is Status.ACCEPTED)
                item["views"] += len(r.views)
                item["evidence"].append(
                    {"service": r.service, "score": r.score, "text": r.text, "robot": r.robot_id,
                     "request": r.request_id, "stamp": r.stamp, "version": r.version,
                     "status": s.value, "views": len(r.views)}
                )  # fmt: skip
            return {
                "version": self.store.version(),
                "labels": sorted(labels.values(), key=lambda x: str(x["label"])),
                "counters": dict(self.counters),
            }

    def lookup(
        self, views: Sequence[np.ndarray], mission_doubtful: bool = True
    ) -> LearnedAnswer | None:
        """A learned label for an object's views, or None (then ask the public cloud)."""
        if not mission_doubtful:
            self.counters["lookup_skipped_confident"] += 1
            return None
        with self._lock:
            table, tagged = self._table, list(self._table_labels)
        if not any(ok for _, ok in tagged) or not views:
            self.counters["lookup_empty"] += 1
            return None
        names = sorted({x for x, _ in tagged})
        lab_idx = np.array([names.index(x) for x, _ in tagged])
        accepted = np.array([ok for _, ok in tagged])
        votes: Counter[str] = Counter()
        best_s: dict[str, float] = {}
        n = 0
        for v in views:
            try:
                s, _, _ = descriptor_set(v, self.cfg.esf_seed)
            except EdgeError as exc:
                self.counters["lookup_bad_view"] += 1
                log.info("knowledge lookup: view skipped: %s", exc)
                continue
            n += 1
            w, score = view_score(set_vector(s), table, lab_idx, accepted, self._known_ref([s]),
                                  self.cfg.guards.max_pair_distance)  # fmt: skip
            if score > self.cfg.min_psi:
                votes[names[w]] += 1
                best_s[names[w]] = max(best_s.get(names[w], 0.0), score)
        if not votes:
            self.counters["lookup_miss"] += 1
            return None
        label, k = votes.most_common(1)[0]
        if k < max(1, math.ceil(self.cfg.min_view_share * n - 1e-9)):
            self.counters["lookup_miss"] += 1
            return None
        self.counters["lookup_hit"] += 1
        with self._lock:
            self._hits[label] += 1
            audit = self.cfg.audit_every > 0 and self._hits[label] % self.cfg.audit_every == 0
            acc = [
                e.row for e, s in zip(self._ex, self._status, strict=True)
                if s is Status.ACCEPTED and e.row.label == label
            ]  # fmt: skip
        evidence = {"exemplars": len(acc), "services": sorted({r.service for r in acc}),
                    "requests": [r.request_id for r in acc][:10]}  # fmt: skip
        return LearnedAnswer(label, best_s[label], k, n, evidence, audit)

    # ---- writes -------------------------------------------------------------------------------
    def teach(
        self,
        label: str,
        service: str,
        score: float | None,
        views: Sequence[np.ndarray],
        robot_id: str,
        request_id: str,
        stamp: float,
        text: str = "",
    ) -> TeachOutcome:
        """Offer a public answer as evidence (see TeachOutcome). Durable when it returns."""
        name = guards.canonical(label)
        refusal = guards.admit(name, score, self.known, self.cfg.guards, self.maps_to)
        if refusal is not None:
            return self._refuse(name, refusal.value, service, score, request_id)
        stored: list[StoredView] = []
        for v in views:
            try:
                stored.append(StoredView(*descriptor_set(v, self.cfg.esf_seed)))
            except EdgeError as exc:
                self.counters["teach_bad_view"] += 1
                log.info("knowledge teach %s: view skipped: %s", request_id, exc)
        if not stored:
            return self._refuse(name, "no_views", service, score, request_id)
        with self._lock:
            row = self.store.add_exemplar(
                name, service, score, text or label, robot_id, request_id, stamp, stored
            )
            if row is None:
                self.counters["teach_duplicate"] += 1
                return TeachOutcome("duplicate", name, "", self.store.version())
            self._append(row)
            self._reassess()
            status = self._status[-1]
        self.counters[f"teach_{status.value}"] += 1
        word = "learned" if status is Status.ACCEPTED else status.value
        return TeachOutcome(word, name, "", self.store.version(), row.exemplar_id)

    def _refuse(
        self, name: str, reason: str, service: str, score: float | None, request_id: str
    ) -> TeachOutcome:
        self.counters[f"teach_rejected_{reason}"] += 1
        version = self.store.log(
            "refused", name, {"reason": reason, "service": service, "score": score,
                              "request": request_id},
        )  # fmt: skip
        log.info("knowledge: %r from %s refused (%s)", name, service, reason)
        return TeachOutcome("rejected", name, reason, version)

    def delete(self, label: str) -> int:
        """Forget a label at once (tombstoned in the store); KnowledgeError if it is not known."""
        name = guards.canonical(label)
        with self._lock:
            keep = [i for i, e in enumerate(self._ex) if e.row.label != name]
            if len(keep) == len(self._ex):
                raise KnowledgeError(f"no learned label {name!r}")
            version, _ = self.store.delete_label(name)
            self._ex = [self._ex[i] for i in keep]
            self._pair = self._pair[np.ix_(keep, keep)]
            self._status = [self._status[i] for i in keep]
            self._reassess()
        return version

    def rename(self, label: str, new: str) -> int:
        """Rename a label (merging into `new` if it exists); refused if `new` is a known class."""
        old, name = guards.canonical(label), guards.canonical(new)
        refusal = guards.admit(name, None, self.known, self.cfg.guards, self.maps_to)
        if refusal is not None:
            raise KnowledgeError(f"cannot rename {old!r} to {name!r}: {refusal.value}")
        with self._lock:
            if not any(e.row.label == old for e in self._ex):
                raise KnowledgeError(f"no learned label {old!r}")
            version, _ = self.store.rename_label(old, name)
            for e in self._ex:
                if e.row.label == old:
                    e.row = _relabel(e.row, name)
            self._reassess()
        return version

    # ---- async wrappers (the daemon's loop) ---------------------------------------------------
    async def _run(self, pool: ThreadPoolExecutor, fn: Callable[..., T], *a: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(pool, functools.partial(fn, *a))

    async def alookup(
        self, views: Sequence[np.ndarray], mission_doubtful: bool = True
    ) -> LearnedAnswer | None:
        return await self._run(self._reader, self.lookup, views, mission_doubtful)

    async def ateach(self, *args: Any, **kw: Any) -> TeachOutcome:
        return await self._run(self._writer, functools.partial(self.teach, *args, **kw))

    async def adelete(self, label: str) -> int:
        return await self._run(self._writer, self.delete, label)

    async def arename(self, label: str, new: str) -> int:
        return await self._run(self._writer, self.rename, label, new)

    async def alisting(self) -> dict[str, Any]:
        return await self._run(self._reader, self.listing)

    def close(self) -> None:
        self._writer.shutdown(wait=True)
        self._reader.shutdown(wait=True)
        self.store.close()


def _relabel(row: StoredExemplar, label: str) -> StoredExemplar:
    from dataclasses import replace

    return replace(row, label=label)
