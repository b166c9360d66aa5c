"""Background retraining of the SVM voter with the learned labels; checked, swapped, reversible.

The view matcher uses accepted exemplars at once (learner.py); the voter needs a fit. A retrain:

1. training set = the base model's training views (`base_train`: the data set's descriptor
   sets; else the base matcher's per-view set statistics, a subsample; optionally at most
   `base_per_class` per class) + every view of every accepted
   exemplar, under class list = base classes + the learned labels (sorted);
2. fit the one-vs-one SVC, export to ONNX (`training.export.write_model_dir`) into a temporary
   directory under `root`, together with a matcher over the same views;
3. held-out check: accuracy on the known classes' held-out views (by class name; a known view
   called by a learned label is wrong) of the candidate vs the active model;
4. swap only if candidate ≥ active − `tolerance`: the directory is renamed to `mNNNN`, the
   `current` symlink replaced atomically (`os.replace`), the model recorded active in the store;
   otherwise it is kept as `rejected-mNNNN` and recorded inactive. Listeners hear of a swap.

Rollback makes the previous swapped model (or the base model) active again. Triggers: a size
trigger (`min_new_exemplars` accepted exemplars since the last fit) or the schedule (`every_s`
with anything new), checked every `check_every_s` by a daemon thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import shutil
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from edge_server.errors import KnowledgeError, ModelError
from edge_server.knowledge.learner import KnowledgeBase
from edge_server.knowledge.swap import fsync_dir, fsync_tree, point_symlink
from edge_server.recognition.matcher import ViewMatcher, set_stats
from edge_server.recognition.onnx_voter import OnnxVoter, voter_features
from edge_server.recognition.recognizer import Recognizer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RetrainConfig:
    """every_s: schedule (s); min_new_exemplars: size trigger (≥ 1); check_every_s: poll (s);
    tolerance: allowed drop of known-class held-out accuracy, in [0, 1]; c, gamma: the SVC's
    (None: the base model card's, else C=10, gamma="scale");
    base_per_class: cap on base views per class (None: all); seed: subsampling seed."""

    every_s: float = 3600.0
    min_new_exemplars: int = 3
    check_every_s: float = 10.0
    tolerance: float = 0.0
    c: float | None = None
    gamma: str | float | None = None
    base_per_class: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if self.every_s <= 0 or self.check_every_s <= 0 or self.min_new_exemplars < 1:
            raise KnowledgeError("retrain: every_s, check_every_s > 0, min_new_exemplars >= 1")
        if not 0.0 <= self.tolerance <= 1.0:
            raise KnowledgeError("retrain: tolerance must be in [0, 1]")


def held_out_from_dataset(path: Path, sets: bool = False) -> tuple[np.ndarray, list[str]]:
    """A data set builder's npz (`eval.npz`: held-out instances; `train.npz`) as (ESF (M, 640)
    or, with `sets`, descriptor sets (M, G, 640), class names)."""
    from edge_server.training.dataset import load

    d = load(path)
    classes = [str(c) for c in d["classes"]]
    return d["sets" if sets else "esf"], [classes[int(i)] for i in d["label"]]


def held_out_from_check(model_dir: Path, classes: tuple[str, ...]) -> tuple[np.ndarray, list[str]]:
    """The model directory's `voter_check.npz` as (ESF (M, 640), class names) — the fallback
    held-out set when no data set is given (its features are √ESF)."""
    with np.load(model_dir / "voter_check.npz", allow_pickle=False) as z:
        esf = np.square(z["features"].astype(np.float32))
        names = [classes[int(i)] for i in z["labels"]]
    return esf, names


def known_accuracy(
    voter: OnnxVoter, classes: tuple[str, ...], esf: np.ndarray, names: list[str]
) -> float:
    """Share of held-out views whose voter winner's name equals their class name."""
    if len(names) == 0:
        return float("nan")
    won = voter.vote(voter_features(esf)).winner
    return float(np.mean([classes[int(w)] == n for w, n in zip(won, names, strict=True)]))


class Retrainer:
    """Owns `root` (models trained here); the base model directory is never written."""

    def __init__(
        self,
        kb: KnowledgeBase,
        base_dir: Path,
        root: Path,
        cfg: RetrainConfig | None = None,
        held_out: tuple[np.ndarray, list[str]] | None = None,
        base_train: tuple[np.ndarray, list[str]] | None = None,
    ) -> None:
        self.kb, self.base_dir, self.root = kb, Path(base_dir), Path(root)
        self.cfg = cfg or RetrainConfig()
        self.base = Recognizer.from_model_dir(self.base_dir)
        if self.base.matcher is None:
            raise KnowledgeError(f"{base_dir}: retraining needs the base model's view matcher")
        self.held_out = held_out or held_out_from_check(self.base_dir, self.base.classes)
        self.base_train = base_train  # (ESF sets (N, G, 640), names); None: the matcher's views
        self._base_stats: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._listeners: list[Callable[[Path], None]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_fit = time.monotonic()
        self._drop_stale_active()
        self._fitted_n = self._active_report().get("n_exemplars", 0)
        self._fitted_labels = self._active_learned()
        self.current_dir = self._active_path()
        self.current = (
            self.base
            if self.current_dir == self.base_dir
            else Recognizer.from_model_dir(self.current_dir)
        )
        link = self.root / "current"
        if self.current_dir != self.base_dir and (
            not link.is_symlink() or link.resolve() != self.current_dir.resolve()
        ):  # a crash between the store's commit and the symlink: the store is the truth
            self._point_current(self.current_dir)

    # ---- state --------------------------------------------------------------------------------
    def _base_sha(self) -> str | None:
        sha = self.base.card.raw.get("voter", {}).get("sha256")
        return str(sha) if sha else None

    def _drop_stale_active(self) -> None:
        """An active retrained model fitted on another base model (the base was replaced, e.g.
        by `robocloud train --meshes` re-pointing the model link: docs/byo.md) lacks what the
        new base knows: make the base active again; the next refit starts from it."""
        a = self._active()
        if a is None:
            return
        rep = a["report"]
        fitted_on = rep.get("base_voter_sha256")
        classes = list(rep.get("classes", []))
        stale = (fitted_on is not None and fitted_on != self._base_sha()) or (
            classes[: len(self.base.classes)] != list(self.base.classes)
        )
        if not stale:
            return
        log.warning(
            "retrain: the active model %s was fitted on another base model than %s: "
            "the base model is active again (refit follows)", a["path"], self.base_dir,
        )  # fmt: skip
        self.kb.store.activate_model(None, kind="base-changed")
        link = self.root / "current"
        if link.is_symlink():
            link.unlink()

    def _active(self) -> dict[str, Any] | None:
        return next((m for m in self.kb.store.models() if m["active"]), None)

    def _active_report(self) -> dict[str, Any]:
        a = self._active()
        return dict(a["report"]) if a else {}

    def _active_learned(self) -> frozenset[str]:
        """The learned labels the active voter was trained with."""
        return frozenset(self._active_report().get("classes", [])) - set(self.base.classes)

    def _learned_now(self) -> frozenset[str]:
        return frozenset(k for k, v in self.kb.label_status().items() if v == "learned")

    def _active_path(self) -> Path:
        a = self._active()
        return Path(a["path"]) if a else self.base_dir

    def subscribe(self, fn: Callable[[Path], None]) -> None:
        """fn(model dir) after every swap or rollback (e.g. re-initialise the worker pool)."""
        self._listeners.append(fn)

    def describe(self) -> dict[str, Any]:
        """Active model and every recorded one (GET /knowledge)."""
        return {
            "active": str(self.current_dir),
            "base": str(self.base_dir),
            "history": [{k: m[k] for k in ("version", "path", "active", "report")}
                        for m in self.kb.store.models()],
        }  # fmt: skip

    # ---- fit ----------------------------------------------------------------------------------
    def _base_view_stats(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(centroids, stds, labels) of the base training views, computed once (vectorised:
        `set_stats` per set over (N, G, 640) in one reduction)."""
        if self._base_stats is None:
            assert self.base.matcher is not None
            if self.base_train is not None:
                sets, names = self.base_train
                s = np.asarray(sets, dtype=np.float64)
                cent = s.mean(axis=1).astype(np.float32)
                std = s.std(axis=1).astype(np.float32)
                labels = np.array([self.base.classes.index(n) for n in names])
            else:
                table = self.base.matcher._table  # (V, 2F): set centroid ‖ set std per view
                f = table.shape[1] // 2
                cent, std, labels = table[:, :f], table[:, f:], self.base.matcher.labels
            self._base_stats = (cent, std, labels)
        return self._base_stats

    def _training_set(
        self,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
        cent_all, std_all, labels = self._base_view_stats()
        keep = np.arange(labels.shape[0])
        if self.cfg.base_per_class is not None:
            rng = np.random.default_rng(self.cfg.seed)
            keep = np.concatenate([
                rng.permutation(np.flatnonzero(labels == k))[: self.cfg.base_per_class]
                for k in range(len(self.base.classes))
            ])  # fmt: skip
        cent, std, y = cent_all[keep], std_all[keep], labels[keep]
        acc = self.kb.accepted()
        learned = sorted({e.label for e in acc} - set(self.base.classes))
        classes = (*self.base.classes, *learned)
        lc, ls, ly = [], [], []
        for e in acc:
            if e.label not in learned:
                continue
            for v in e.views:
                c, s = set_stats(v.descriptors)
                lc.append(c)
                ls.append(s)
                ly.append(classes.index(e.label))
        if lc:
            cent = np.vstack([cent, np.stack(lc)])
            std = np.vstack([std, np.stack(ls)])
            y = np.concatenate([y, np.array(ly)])
        esf = cent / np.clip(cent.sum(axis=1, keepdims=True), 1e-12, None)
        return esf.astype(np.float32), std.astype(np.float32), cent, y.astype(np.int64), classes

    def retrain_now(self) -> dict[str, Any]:
        """Fit, check and (if not worse on the known classes) swap; returns the report. The fit,
        export and candidate check run in a child process (`_in_child`). With no learned label
        left the base model becomes active again."""
        report, changed = self._retrain_locked()
        if changed:
            self._notify()
        return report

    def _retrain_locked(self) -> tuple[dict[str, Any], bool]:
        with self._lock:
            t0 = time.perf_counter()
            n_ex = self.kb.n_accepted()
            esf, std, cent, y, classes = self._training_set()
            self._fitted_labels = frozenset(classes) - set(self.base.classes)
            if len(classes) == len(self.base.classes):
                self._fitted_n, self._last_fit = n_ex, time.monotonic()
                if self.current_dir == self.base_dir:
                    return {"swapped": False, "reason": "no learned labels",
                            "n_exemplars": n_ex}, False  # fmt: skip
                # every label the active voter learned was deleted, renamed away or aged out
                self.kb.store.activate_model(None, kind="retrain")
                link = self.root / "current"
                if link.is_symlink():
                    link.unlink()
                self.current, self.current_dir = self.base, self.base_dir
                log.info("retrain: no learned labels left: the base model is active again")
                return {"swapped": True, "reason": "no learned labels: base model",
                        "n_exemplars": n_ex, "path": str(self.base_dir)}, True  # fmt: skip
            card = self.base.card.raw.get("voter", {})
            c = self.cfg.c if self.cfg.c is not None else float(card.get("C", 10.0))
            gamma = self.cfg.gamma if self.cfg.gamma is not None else card.get("gamma", "scale")
            number = len(self.kb.store.models()) + 1
            tmp = self.root / f".tmp-m{number:04d}"
            shutil.rmtree(tmp, ignore_errors=True)
            ho_esf, ho_names = self.held_out
            learned = [c for c in classes if c not in self.base.classes]
            info = {
                "knowledge": {
                    "version": self.kb.store.version(),
                    "base": str(self.base_dir),
                    "learned": learned,
                }
            }
            job = _FitJob(
                esf, std, cent, y, classes, self.base.other_class, self.base.card.esf_seed,
                self.base.matcher.r if self.base.matcher else 0.0, c, gamma, str(tmp), info,
                ho_esf, ho_names,
            )  # fmt: skip
            acc_new = _in_child(job, self.root / f".job-m{number:04d}")
            acc_cur = known_accuracy(self.current.voter, self.current.classes, ho_esf, ho_names)
            swap = bool(acc_new >= acc_cur - self.cfg.tolerance)
            report: dict[str, Any] = {
                "swapped": swap, "known_accuracy_candidate": acc_new,
                "known_accuracy_active": acc_cur, "classes": list(classes),
                "n_exemplars": n_ex, "n_train_views": len(y),
                "n_held_out": len(ho_names), "seconds": round(time.perf_counter() - t0, 2),
                "base_voter_sha256": self._base_sha(),
            }  # fmt: skip
            final = self.root / (f"m{number:04d}" if swap else f"rejected-m{number:04d}")
            shutil.rmtree(final, ignore_errors=True)
            fsync_tree(tmp)
            os.rename(tmp, final)
            fsync_dir(self.root)
            report["path"] = str(final)
            self._fitted_n, self._last_fit = n_ex, time.monotonic()
            if not swap:
                self.kb.store.add_model(str(final), report, active=False)
                log.warning("retrain: candidate %s rejected (known acc %.3f < %.3f)",
                            final.name, acc_new, acc_cur)  # fmt: skip
                return report, False
            self.kb.store.add_model(str(final), report, active=True)
            self._point_current(final)
            log.info(
                "retrain: swapped in %s (known acc %.3f vs %.3f)", final.name, acc_new, acc_cur
            )
        return report, True

    def _point_current(self, target: Path) -> None:
        """Atomically repoint `root/current` and load the model in memory."""
        point_symlink(self.root / "current", target)
        self.current = Recognizer.from_model_dir(target)
        self.current_dir = target

    def _notify(self) -> None:
        for fn in self._listeners:
            try:
                fn(self.current_dir)
            except Exception:  # a listener must not break the retrainer
                log.exception("retrain listener failed")

    # ---- rollback -----------------------------------------------------------------------------
    def rollback(self, to: int | str | None = "previous") -> dict[str, Any]:
        """Activate an earlier model: "previous" (the swapped model before the active one, else
        the base), a recorded model version, or None (the base model)."""
        with self._lock:
            models = self.kb.store.models()
            swapped = [m for m in models if m["report"].get("swapped")]
            active = next((m for m in models if m["active"]), None)
            target: dict[str, Any] | None
            if to == "previous":
                if active is None:
                    raise KnowledgeError("the base model is active: nothing to roll back")
                before = [m for m in swapped if m["version"] < active["version"]]
                target = before[-1] if before else None
            elif to is None:
                target = None
            else:
                target = next((m for m in swapped if m["version"] == to), None)
                if target is None:
                    raise KnowledgeError(f"no swapped-in model with version {to}")
            path = Path(target["path"]) if target else self.base_dir
            try:
                Recognizer.from_model_dir(path)
            except ModelError as exc:
                raise KnowledgeError(f"cannot roll back to {path}: {exc}") from exc
            version = self.kb.store.activate_model(target["version"] if target else None)
            if target is None:
                link = self.root / "current"
                if link.is_symlink():
                    link.unlink()
                self.current, self.current_dir = self.base, self.base_dir
            else:
                self._point_current(path)
            log.info("retrain: rolled back to %s (event %d)", path, version)
        self._notify()
        return {"active": str(self.current_dir), "version": version,
                "model": target["version"] if target else None}  # fmt: skip

    async def arollback(self, to: int | str | None = "previous") -> dict[str, Any]:
        return await asyncio.get_running_loop().run_in_executor(None, self.rollback, to)

    # ---- background ---------------------------------------------------------------------------
    def due(self) -> bool:
        """Size trigger or schedule reached? Or has a label the active voter names been deleted,
        renamed or aged out since the last fit (then refit at once without it)?"""
        now = self._learned_now()
        if now != self._fitted_labels and self._active_learned() - now:
            return True
        new = self.kb.n_accepted() - self._fitted_n
        if new >= self.cfg.min_new_exemplars:
            return True
        return new > 0 and time.monotonic() - self._last_fit >= self.cfg.every_s

    def start(self) -> Retrainer:
        self._thread = threading.Thread(target=self._run, name="kb-retrain", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.cfg.check_every_s):
            try:
                if self.due():
                    self.retrain_now()
            except Exception:  # keep the loop alive; the failure is logged and retried later
                log.exception("retrain failed")
                self._last_fit = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


_ARRAYS = ("esf", "std", "cent", "y", "ho_esf")


@dataclass(frozen=True)
class _FitJob:
    """Everything the child process needs to fit, export and check one candidate. The large
    arrays travel as .npy files in `job_dir` (`save`/`load`), not through the pipe: pickling
    ~70 MB into it held the parent's GIL for ~80 ms."""

    esf: np.ndarray
    std: np.ndarray
    cent: np.ndarray
    y: np.ndarray
    classes: tuple[str, ...]
    other_class: str
    esf_seed: int
    matcher_r: float
    c: float
    gamma: str | float
    out_dir: str
    info: dict[str, Any]
    ho_esf: np.ndarray
    ho_names: list[str]

    def save(self, job_dir: Path) -> _FitJob:
        """Write the arrays to `job_dir`; returns this job with empty arrays (cheap to send)."""
        job_dir.mkdir(parents=True, exist_ok=True)
        for name in _ARRAYS:
            np.save(job_dir / f"{name}.npy", getattr(self, name))
        empty = np.zeros(0)
        info = {**self.info, "_job_dir": str(job_dir)}
        return replace(self, esf=empty, std=empty, cent=empty, y=empty, ho_esf=empty, info=info)

    def load(self) -> _FitJob:
        job_dir = Path(self.info["_job_dir"])
        a = {n: np.load(job_dir / f"{n}.npy") for n in _ARRAYS}
        info = {k: v for k, v in self.info.items() if k != "_job_dir"}
        return replace(
            self, esf=a["esf"], std=a["std"], cent=a["cent"], y=a["y"], ho_esf=a["ho_esf"],
            info=info,
        )  # fmt: skip


def _fit_export_check(job: _FitJob) -> float:
    """(child) Fit the SVC, export voter + matcher + card to `job.out_dir`, load it back and
    return its known-class accuracy on the held-out views."""
    from edge_server.training.export import fit_voter, write_model_dir

    job = job.load()
    svc = fit_voter(job.esf, job.y, job.c, job.gamma)
    matcher = ViewMatcher(job.cent, job.std, job.y, job.classes, job.matcher_r)
    step = max(1, len(job.y) // 64)
    write_model_dir(
        Path(job.out_dir), svc, matcher, job.classes, job.other_class, job.esf_seed,
        (voter_features(job.esf[::step]), job.y[::step]), job.info,
    )  # fmt: skip
    candidate = Recognizer.from_model_dir(Path(job.out_dir))
    return known_accuracy(candidate.voter, job.classes, job.ho_esf, job.ho_names)


def _lower_priority() -> None:
    """(child) Yield the CPU to the edge daemon's event loop (it answers deadlines)."""
    with contextlib.suppress(OSError):
        os.nice(10)


def _in_child(job: _FitJob, job_dir: Path) -> float:
    """Run `_fit_export_check` in a fresh spawned process at lower priority: the fit and the
    ONNX export hold the GIL for long stretches (measured: a retrain in a thread stalled the
    daemon's event loop by up to 0.86 s; docs/knowledge.md)."""
    small = job.save(job_dir)
    try:
        return _run_child(small)
    finally:
        shutil.rmtree(job_dir, ignore_errors=True)


def _run_child(job: _FitJob) -> float:
    with ProcessPoolExecutor(
        1, mp_context=multiprocessing.get_context("spawn"), initializer=_lower_priority
    ) as pool:
        return float(pool.submit(_fit_export_check, job).result())
